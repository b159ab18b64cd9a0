//! Scenario: what the user describes (cell, pressure, materials, layout, noise,
//! lattice, ensemble, evaluation grid), parsed from TOML or a preset, patched by
//! `--set` overrides and validated once into typed values.
//!
//! Everything downstream receives a [`Scenario`] that is known to be valid; no
//! later stage re-checks user input. Lengths are in cm, angles in degrees, y runs
//! across the cell (y = 0 at the cell centre), z up from the bottom.

pub mod polygon;
pub mod regular;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Default realizations per lattice draw and per block of a batch. 200
/// amortises building an isotropic lattice (points, Delaunay, crossing table:
/// ~25 ms for the paper's cell) over ~160 ms of CPU solving on one thread,
/// and gives ≥ 5 draws per batch at the default N = 10 000 and 10 batches, so
/// batch error bars include the scatter between lattice draws.
pub const DEFAULT_REDRAW_EVERY: u64 = 200;

/// Upper bound on node count accepted before the memory estimate even runs.
const MAX_NODES: f64 = 50.0e6;

/// Which of the two L-shaped sliders translates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Moving {
    /// The slider holding the right wall and the y > split half of the bottom.
    Right,
    /// The slider holding the left wall and the y < split half of the bottom.
    Left,
}

/// How the pressure depends on position.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PressureLaw {
    /// p = 1 everywhere (no gravity).
    Uniform,
    /// p = H − z (gravity, ρg = 1; an overall factor never changes a path).
    Hydrostatic,
}

/// The law of the random bond factors ξ.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseLaw {
    /// ξ = 1 + Δ·U(−1, 1), Δ in (0, 1).
    Uniform,
}

/// Lattice families.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LatticeKind {
    /// Random points of density 1/a², Delaunay bonds plus second neighbours.
    Isotropic,
    /// Triangular lattice, rows horizontal, first and second neighbours.
    Triangular12,
    /// Square lattice, 8 neighbours.
    Square8,
    /// Square lattice, 16 neighbours (adds the knight moves).
    Square16,
    /// Square lattice, 32 neighbours (all primitive steps up to 3).
    Square32,
}

impl LatticeKind {
    /// Every kind, in the order they are documented.
    pub const ALL: [LatticeKind; 5] = [
        LatticeKind::Isotropic,
        LatticeKind::Triangular12,
        LatticeKind::Square8,
        LatticeKind::Square16,
        LatticeKind::Square32,
    ];

    /// The name used in TOML and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            LatticeKind::Isotropic => "isotropic",
            LatticeKind::Triangular12 => "triangular12",
            LatticeKind::Square8 => "square8",
            LatticeKind::Square16 => "square16",
            LatticeKind::Square32 => "square32",
        }
    }

    /// Parses a name as written in TOML.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// Which side of a half-plane interface a region covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// The side the normal (sin φ, cos φ) points into (the upper side).
    Above,
    /// The other side.
    Below,
}

/// The cell's geometry (`cell.geometry`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Geometry {
    /// A straight split-bottom cell: the cross-section spans y in
    /// [−W/2, W/2], every bond costs μ p ℓ.
    #[default]
    Planar,
    /// The axisymmetric split-bottom (Couette) cell: the cross-section is the
    /// (r, z) half plane r in [0, R_out], the axis at r = 0; a bond costs
    /// μ p ℓ (r_mid / R_s)² and every axis node is a sink (docs/model.md §4.10).
    Axisymmetric,
}

impl Geometry {
    fn is_planar(&self) -> bool {
        *self == Geometry::Planar
    }
}

/// The cell: a split-bottom cell seen in cross-section, straight (planar) or
/// axisymmetric.
///
/// For `geometry = "axisymmetric"` the user gives `outer_radius_cm`,
/// `split_radius_cm` and `height_cm`; validation then sets `width_cm` to the
/// outer radius and `split_cm` to the split radius (the cross-section's
/// extent and the split's position along its first coordinate, r), so that
/// every consumer of the cell's size works unchanged. Those two derived
/// fields are never written back (scenario.toml holds the radii), and a
/// TOML `width_cm`, `split_cm`, `mirror` or `exit_cm` is refused for this
/// geometry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, into = "CellToml")]
pub struct Cell {
    /// `planar` (default) or `axisymmetric`.
    #[serde(default)]
    pub geometry: Geometry,
    /// Width W (cm); the cell spans y in [−W/2, W/2]. Axisymmetric: the
    /// outer radius (derived, not given).
    #[serde(default = "missing_length")]
    pub width_cm: f64,
    /// Filling height H (cm); the free surface is at z = H.
    pub height_cm: f64,
    /// Position of the split line at the bottom (cm). Axisymmetric: the
    /// split radius (derived, not given).
    #[serde(default)]
    pub split_cm: f64,
    /// Axisymmetric only: the outer radius R_out (cm); r in [0, R_out].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outer_radius_cm: Option<f64>,
    /// Axisymmetric only: the split radius R_s (cm), 0 < R_s < R_out: the
    /// bottom's outer ring r > R_s and the outer wall rotate, the inner disk
    /// rests.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split_radius_cm: Option<f64>,
    /// Which slider moves.
    #[serde(default = "default_moving")]
    pub moving: Moving,
    /// Reflect the whole scenario y → −y (geometry, lattice, medium and the
    /// moving slider). A mirrored run gives the mirror image of D exactly.
    #[serde(default)]
    pub mirror: bool,
    /// Fix the zone's exit at the free surface to y = `exit_cm` (the top node
    /// nearest to it), as in the original refraction study with both ends
    /// fixed; `None` (the default) leaves the exit free. The source stays at
    /// the split. Mirrored with the rest of the scenario.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exit_cm: Option<f64>,
}

impl Cell {
    /// The cross-section's extent along its first coordinate (cm):
    /// [−W/2, W/2] for a planar cell, [0, R_out] (r) for an axisymmetric one.
    pub fn y_range(&self) -> (f64, f64) {
        match self.geometry {
            Geometry::Planar => (-self.width_cm / 2.0, self.width_cm / 2.0),
            Geometry::Axisymmetric => (0.0, self.width_cm),
        }
    }

    /// True for `geometry = "axisymmetric"`.
    pub fn is_axisymmetric(&self) -> bool {
        self.geometry == Geometry::Axisymmetric
    }

    /// Name of the first coordinate in outputs: `y` (planar) or `r`.
    pub fn coordinate(&self) -> &'static str {
        if self.is_axisymmetric() { "r" } else { "y" }
    }

    /// The geometric factor of a bond's cost at first coordinate `y`
    /// (the bond midpoint): 1 for a planar cell, (r / R_s)² for an
    /// axisymmetric one (a surface of revolution of radius r dissipates
    /// ∝ μ p r per unit area, and the slip velocity grows ∝ r).
    #[inline]
    pub fn geometric_factor(&self, y: f64) -> f64 {
        match self.geometry {
            Geometry::Planar => 1.0,
            Geometry::Axisymmetric => (y / self.split_cm).powi(2),
        }
    }
}

fn default_moving() -> Moving {
    Moving::Right
}

/// A `cell.width_cm` that was not given (NaN; planar validation requires it).
fn missing_length() -> f64 {
    f64::NAN
}

/// [`Cell`] as written to TOML: an axisymmetric cell keeps its radii and
/// leaves out the derived `width_cm` and `split_cm`.
#[derive(Serialize)]
struct CellToml {
    #[serde(skip_serializing_if = "Geometry::is_planar")]
    geometry: Geometry,
    #[serde(skip_serializing_if = "Option::is_none")]
    width_cm: Option<f64>,
    height_cm: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    split_cm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    outer_radius_cm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    split_radius_cm: Option<f64>,
    moving: Moving,
    mirror: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    exit_cm: Option<f64>,
}

impl From<Cell> for CellToml {
    fn from(c: Cell) -> Self {
        let planar = c.geometry.is_planar();
        CellToml {
            geometry: c.geometry,
            width_cm: planar.then_some(c.width_cm),
            height_cm: c.height_cm,
            split_cm: planar.then_some(c.split_cm),
            outer_radius_cm: c.outer_radius_cm,
            split_radius_cm: c.split_radius_cm,
            moving: c.moving,
            mirror: c.mirror,
            exit_cm: c.exit_cm,
        }
    }
}

/// Pressure section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pressure {
    /// `uniform` or `hydrostatic`.
    pub law: PressureLaw,
    /// Overall factor (ρg for hydrostatic, p itself for uniform). It scales
    /// every cost alike and so never changes a path; default 1.
    #[serde(default = "default_pressure_scale")]
    pub scale: f64,
}

fn default_pressure_scale() -> f64 {
    1.0
}

impl Default for Pressure {
    fn default() -> Self {
        Pressure {
            law: PressureLaw::Hydrostatic,
            scale: 1.0,
        }
    }
}

/// A material as written: a friction coefficient or an angle of repose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialSpec {
    /// Effective friction coefficient μ (> 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<f64>,
    /// Angle of repose θr in degrees, μ = tan θr (0 < θr < 90).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub repose_deg: Option<f64>,
    /// Bulk density ρ (relative units, default 1): with hydrostatic pressure
    /// p(y, z) is the overburden ∫_z^H ρ dz' of the column above the point
    /// (docs/model.md §2.2). Ignored by uniform pressure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub density: Option<f64>,
}

/// One region of the material layout; later regions paint over earlier ones.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Region {
    /// A half-plane bounded by a straight interface of inclination φ that meets
    /// the free surface at y = `surface_y_cm` and descends toward +y.
    HalfPlane {
        /// Material name.
        material: String,
        /// Inclination φ of the interface to the horizontal, degrees, (0, 90].
        phi_deg: f64,
        /// Where the interface meets the free surface (cm).
        surface_y_cm: f64,
        /// Which side of the interface the material fills.
        #[serde(default = "default_side")]
        side: Side,
    },
    /// A horizontal layer z_min ≤ z < z_max.
    Layer {
        /// Material name.
        material: String,
        /// Bottom of the layer (cm).
        z_min_cm: f64,
        /// Top of the layer (cm).
        z_max_cm: f64,
    },
    /// A simple polygon, vertices (y, z) in cm in order (either orientation,
    /// closed implicitly), clipped to the cell: vertices may lie outside it,
    /// but some of its area must lie inside. A point on an edge follows the
    /// half-open rule of [`crate::scenario::polygon`] (inside iff the polygon lies on
    /// its +y side, on a horizontal edge its +z side).
    Polygon {
        /// Material name.
        material: String,
        /// Vertices [y, z] (cm), at least 3, at most [`MAX_POLYGON_VERTICES`].
        vertices_cm: Vec<[f64; 2]>,
    },
}

/// Most vertices a polygon region may have (the simplicity check is O(n²)).
pub const MAX_POLYGON_VERTICES: usize = 4096;

fn default_side() -> Side {
    Side::Above
}

impl Region {
    fn material(&self) -> &str {
        match self {
            Region::HalfPlane { material, .. }
            | Region::Layer { material, .. }
            | Region::Polygon { material, .. } => material,
        }
    }
}

/// The material layout: a base material and regions painted over it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    /// Material everywhere no region covers.
    pub base: String,
    /// Regions, in painting order.
    #[serde(default)]
    pub regions: Vec<Region>,
}

/// How sin α / sin β is measured from an ensemble (docs/model.md §5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SnellSpec {
    /// `auto` (catenary fit of the split side with gravity, straight
    /// without), `catenary` or `straight` (straight lines on both sides, the
    /// chord estimate experiments use).
    #[serde(default)]
    pub method: SnellChoice,
    /// Rows closer than this to the interface (cm) are left out of the fits.
    #[serde(default = "default_snell_margin")]
    pub margin_cm: f64,
}

fn default_snell_margin() -> f64 {
    SnellSpec::DEFAULT_MARGIN_CM
}

impl SnellSpec {
    /// Default margin m (cm) around the interface (docs/model.md §5.2).
    pub const DEFAULT_MARGIN_CM: f64 = 0.45;
}

impl Default for SnellSpec {
    fn default() -> Self {
        Self {
            method: SnellChoice::Auto,
            margin_cm: default_snell_margin(),
        }
    }
}

/// `snell.method`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SnellChoice {
    /// Catenary with gravity, straight without.
    #[default]
    Auto,
    /// A catenary pinned at the split on the split side.
    Catenary,
    /// Straight least-squares lines on both sides.
    Straight,
}

/// Noise section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Noise {
    /// Distribution of the bond factors.
    #[serde(default = "default_noise_law")]
    pub law: NoiseLaw,
    /// Fluctuation amplitude Δ in (0, 1).
    pub delta: f64,
}

fn default_noise_law() -> NoiseLaw {
    NoiseLaw::Uniform
}

impl Default for Noise {
    fn default() -> Self {
        Noise {
            law: NoiseLaw::Uniform,
            delta: 0.5,
        }
    }
}

/// Lattice section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatticeSpec {
    /// Lattice family.
    #[serde(default = "default_kind")]
    pub kind: LatticeKind,
    /// Lattice spacing a (cm); the isotropic lattice has point density 1/a².
    #[serde(default = "default_spacing")]
    pub spacing_cm: f64,
    /// Realizations per block: a new random point set (isotropic lattice)
    /// every this many realizations, and the unit in which realizations are
    /// dealt to batches and shards (every lattice). Default
    /// [`DEFAULT_REDRAW_EVERY`], independent of N.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub redraw_every: Option<u64>,
}

fn default_kind() -> LatticeKind {
    LatticeKind::Isotropic
}
fn default_spacing() -> f64 {
    0.05
}

impl Default for LatticeSpec {
    fn default() -> Self {
        LatticeSpec {
            kind: default_kind(),
            spacing_cm: default_spacing(),
            redraw_every: None,
        }
    }
}

/// Ensemble section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnsembleSpec {
    /// Number of independent random media N.
    #[serde(default = "default_realizations")]
    pub realizations: u64,
    /// Master seed; realization k's medium is a pure function of (seed, k).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Number of batches kept apart for error bars: blocks of
    /// `lattice.redraw_every` realizations dealt round-robin (a batch that
    /// got no block yet reports no realizations).
    #[serde(default = "default_batches")]
    pub batches: u32,
}

fn default_realizations() -> u64 {
    10_000
}
fn default_seed() -> u64 {
    1
}
fn default_batches() -> u32 {
    10
}

impl Default for EnsembleSpec {
    fn default() -> Self {
        EnsembleSpec {
            realizations: default_realizations(),
            seed: default_seed(),
            batches: default_batches(),
        }
    }
}

/// Evaluation grid section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Target cell size (cm); the grid has round(W/cell) × round(H/cell) cells.
    #[serde(default = "default_cell")]
    pub cell_cm: f64,
}

fn default_cell() -> f64 {
    0.05
}

impl Default for GridSpec {
    fn default() -> Self {
        GridSpec {
            cell_cm: default_cell(),
        }
    }
}

/// A scenario as written: every section, before validation. Parse one from
/// TOML, build one in code, or take a validated scenario's with
/// [`Scenario::spec`]; [`Scenario::new`] validates it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    /// Free-form label (the preset name for presets; `custom` if absent).
    #[serde(default = "default_name")]
    pub name: String,
    /// Cell geometry.
    pub cell: Cell,
    /// Pressure law and overall factor.
    #[serde(default)]
    pub pressure: Pressure,
    /// Materials by name.
    pub materials: BTreeMap<String, MaterialSpec>,
    /// Material layout.
    pub layout: Layout,
    /// Noise law.
    #[serde(default)]
    pub noise: Noise,
    /// Lattice.
    #[serde(default)]
    pub lattice: LatticeSpec,
    /// Ensemble size and seed.
    #[serde(default)]
    pub ensemble: EnsembleSpec,
    /// Evaluation grid.
    #[serde(default)]
    pub grid: GridSpec,
    /// How refraction angles are measured.
    #[serde(default)]
    pub snell: SnellSpec,
}

fn default_name() -> String {
    "custom".into()
}

/// A resolved material.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Material {
    /// Name as used in the layout.
    pub name: String,
    /// Friction coefficient μ.
    pub friction: f64,
    /// Bulk density ρ (1 unless `materials.NAME.density` is set).
    pub density: f64,
}

/// A validated scenario: a [`ScenarioSpec`] known to be valid, sealed.
///
/// Construct with [`Scenario::from_toml`], [`Scenario::preset`] or
/// [`Scenario::new`]. Its sections are read through `Deref` to the spec
/// (`sc.cell.width_cm`) but cannot be changed in place: a changed scenario is
/// derived with [`Scenario::derive`] (or [`Scenario::with_overrides`] for
/// textual `key=value` input), which validates again. Validation depends only
/// on the scenario, never on the machine; whether a run fits in memory is
/// checked by the run's pre-flight.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    spec: ScenarioSpec,
    /// Resolved frictions, indexed by material id (sorted by name).
    resolved: Vec<Material>,
    base_id: usize,
    region_ids: Vec<usize>,
    /// Per region, for a half-plane `(sin φ, cos φ, H cos φ + y_t sin φ)`
    /// (the terms of [`half_plane_g`] that do not depend on the point,
    /// computed once: the lattice builder asks for the material at every
    /// bond midpoint), `None` for the other kinds.
    half_planes: Vec<Option<[f64; 3]>>,
    /// The density every material shares, or `None` ([`Scenario::common_density`]).
    common_density: Option<f64>,
}

impl std::ops::Deref for Scenario {
    type Target = ScenarioSpec;

    fn deref(&self) -> &ScenarioSpec {
        &self.spec
    }
}

impl Serialize for Scenario {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        self.spec.serialize(s)
    }
}

/// The built-in presets: (name, one-line description, TOML text).
pub const PRESETS: [(&str, &str, &str); 6] = [
    (
        "refraction",
        "the paper's refraction cell: phi = 74 deg, corundum below, glass above, gravity",
        include_str!("../../presets/refraction.toml"),
    ),
    (
        "deflection",
        "the paper's deflection cell: phi = 59 deg, glass below, corundum above, gravity",
        include_str!("../../presets/deflection.toml"),
    ),
    (
        "homogeneous",
        "glass only, gravity: a vertical zone centred on the split",
        include_str!("../../presets/homogeneous.toml"),
    ),
    (
        "fermat",
        "both ends fixed: the refraction cell without gravity, exit fixed at y = 1.6 cm",
        include_str!("../../presets/fermat.toml"),
    ),
    (
        "lens",
        "a granular lens: corundum ellipse around the split, glass above, no gravity; exits over 4 cm cost the same",
        include_str!("../../presets/lens.toml"),
    ),
    (
        "couette",
        "the axisymmetric split-bottom (Couette) cell: R_s = 8.5 cm, outer radius 14 cm, H = 0.4 R_s, glass, gravity",
        include_str!("../../presets/couette.toml"),
    ),
];

/// The preset's TOML text, if the name is known.
pub fn preset_text(name: &str) -> Option<&'static str> {
    PRESETS.iter().find(|p| p.0 == name).map(|p| p.2)
}

fn preset_names() -> String {
    PRESETS.iter().map(|p| p.0).collect::<Vec<_>>().join(", ")
}

impl Scenario {
    /// Loads a preset by name, applies `overrides` (`key=value`) and validates.
    pub fn preset(name: &str, overrides: &[String]) -> Result<Self> {
        let text = preset_text(name)
            .ok_or_else(|| Error::scenario("preset", name, format!("one of {}", preset_names())))?;
        Self::from_toml(text, Some(&format!("preset {name}")), overrides)
    }

    /// Parses TOML text, applies `overrides` (`key=value`, TOML values, dotted
    /// keys, array indices as numbers) and validates.
    pub fn from_toml(text: &str, origin: Option<&str>, overrides: &[String]) -> Result<Self> {
        let value: toml::Value = toml::from_str(text).map_err(|e| Error::Parse {
            origin: origin.map(str::to_owned),
            message: e.to_string(),
        })?;
        Self::from_value(value, origin, overrides)
    }

    fn from_value(
        mut value: toml::Value,
        origin: Option<&str>,
        overrides: &[String],
    ) -> Result<Self> {
        for o in overrides {
            apply_override(&mut value, o)?;
        }
        check_cell_keys(&value)?;
        let spec: ScenarioSpec = value
            .try_into()
            .map_err(|e: toml::de::Error| Error::Parse {
                origin: origin.map(str::to_owned),
                message: e.to_string(),
            })?;
        Self::new(spec)
    }

    /// Validates a spec into a scenario; every error names the field, the
    /// value and what is allowed.
    pub fn new(spec: ScenarioSpec) -> Result<Self> {
        validate(spec)
    }

    /// The validated spec.
    pub fn spec(&self) -> &ScenarioSpec {
        &self.spec
    }

    /// Resolved materials, indexed by material id (sorted by name).
    pub fn resolved(&self) -> &[Material] {
        &self.resolved
    }

    /// A changed scenario: `change` edits a copy of the spec, which is then
    /// validated again. Renaming a field breaks the caller at compile time.
    ///
    /// ```
    /// use shearzone::Scenario;
    ///
    /// let sc = Scenario::preset("refraction", &[])?;
    /// let finer = sc.derive(|s| s.lattice.spacing_cm = 0.025)?;
    /// assert_eq!(finer.lattice.spacing_cm, 0.025);
    /// // The original is unchanged, and a bad value is refused with its field.
    /// assert_eq!(sc.lattice.spacing_cm, 0.05);
    /// let err = sc.derive(|s| s.noise.delta = 1.5).unwrap_err();
    /// assert!(err.to_string().contains("noise.delta"));
    /// # Ok::<(), shearzone::Error>(())
    /// ```
    pub fn derive(&self, change: impl FnOnce(&mut ScenarioSpec)) -> Result<Self> {
        let mut spec = self.spec.clone();
        change(&mut spec);
        Self::new(spec)
    }

    /// A changed scenario from textual `key=value` overrides (the form of
    /// `--set` and of a sweep's `--param`), validated again.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self> {
        let value = toml::Value::try_from(&self.spec).map_err(|e| Error::Runtime(e.to_string()))?;
        Self::from_value(value, Some(&format!("scenario {}", self.name)), overrides)
    }

    /// The scenario as TOML text (round-trips through [`Scenario::from_toml`]).
    pub fn to_toml(&self) -> String {
        toml::to_string(&self.spec).expect("a validated scenario serialises")
    }

    /// Sign applied to y when the scenario is mirrored (−1) or not (+1).
    pub fn mirror_sign(&self) -> f64 {
        if self.cell.mirror { -1.0 } else { 1.0 }
    }

    /// Split position after mirroring (cm).
    pub fn split_y(&self) -> f64 {
        self.mirror_sign() * self.cell.split_cm
    }

    /// The fixed exit after mirroring (cm), when `cell.exit_cm` is set.
    pub fn exit_y(&self) -> Option<f64> {
        self.cell.exit_cm.map(|e| self.mirror_sign() * e)
    }

    /// The slider that moves after mirroring.
    pub fn moving(&self) -> Moving {
        match (self.cell.moving, self.cell.mirror) {
            (m, false) => m,
            (Moving::Right, true) => Moving::Left,
            (Moving::Left, true) => Moving::Right,
        }
    }

    /// Material id at (y, z), in the (possibly mirrored) frame.
    #[inline]
    pub fn material_at(&self, y: f64, z: f64) -> usize {
        let y = self.mirror_sign() * y;
        let mut id = self.base_id;
        for (region, rid, hp) in self.painted_regions() {
            if region_contains(region, hp, y, z) {
                id = rid;
            }
        }
        id
    }

    /// The layout's regions in painting order (later ones paint over
    /// earlier ones), each with its material id and, for a half-plane, its
    /// point-free terms.
    fn painted_regions(&self) -> impl Iterator<Item = (&Region, usize, Option<[f64; 3]>)> {
        (self.layout.regions.iter())
            .zip(&self.region_ids)
            .zip(&self.half_planes)
            .map(|((region, &rid), &hp)| (region, rid, hp))
    }

    /// Friction coefficient at (y, z).
    #[inline]
    pub fn friction_at(&self, y: f64, z: f64) -> f64 {
        self.resolved[self.material_at(y, z)].friction
    }

    /// `friction_at(y, z) * pressure_at(y, z)` and the geometric factor at
    /// each of `points` (y in the possibly mirrored frame), into `mu_p` and
    /// `factor` (cleared first): the same operations, so the same bits, as
    /// the per-point functions, with the regions tested one at a time over
    /// all points (a loop per region instead of a walk through the regions
    /// per point). `ids` is scratch for the material ids.
    pub fn friction_pressure_at(
        &self,
        points: &[[f64; 2]],
        ids: &mut Vec<usize>,
        mu_p: &mut Vec<f64>,
        factor: &mut Vec<f64>,
    ) {
        let sign = self.mirror_sign();
        ids.clear();
        ids.resize(points.len(), self.base_id);
        for (region, rid, hp) in self.painted_regions() {
            for (id, &[y, z]) in ids.iter_mut().zip(points) {
                if region_contains(region, hp, sign * y, z) {
                    *id = rid;
                }
            }
        }
        // μ p: `pressure_at`'s law, decided once for all points instead of
        // once per point (the unit test below holds the two to the same bits).
        mu_p.clear();
        let scale = self.pressure.scale;
        let friction = |id: usize| self.resolved[id].friction;
        let pairs = ids.iter().zip(points);
        match (self.pressure.law, self.common_density()) {
            (PressureLaw::Uniform, _) => {
                mu_p.extend(pairs.map(|(&id, _)| friction(id) * (scale * 1.0)))
            }
            (PressureLaw::Hydrostatic, Some(1.0)) => {
                let h = self.cell.height_cm;
                mu_p.extend(pairs.map(|(&id, p)| friction(id) * (scale * (h - p[1]))))
            }
            (PressureLaw::Hydrostatic, Some(rho)) => {
                let h = self.cell.height_cm;
                mu_p.extend(pairs.map(|(&id, p)| friction(id) * (scale * (rho * (h - p[1])))))
            }
            (PressureLaw::Hydrostatic, None) => mu_p
                .extend(pairs.map(|(&id, p)| friction(id) * (scale * self.overburden(p[0], p[1])))),
        }
        factor.clear();
        factor.extend(points.iter().map(|p| self.cell.geometric_factor(p[0])));
    }

    /// Pressure at (y, z), y in the (possibly mirrored) frame.
    ///
    /// Uniform: `pressure.scale` (densities play no part). Hydrostatic: the
    /// overburden `scale · ∫_z^H ρ(y, z') dz'` of the column above the point
    /// (docs/model.md §2.2). When every material has the same density ρ this
    /// is `scale · ρ (H − z)`, and for ρ = 1 exactly the former
    /// `scale · (H − z)`, bit for bit. Otherwise the column [z, H] is cut at
    /// every crossing with a region boundary (half-plane lines, layer
    /// boundaries, polygon edges) and each piece adds ρ of the material at its
    /// midpoint times its length: exact for piecewise-constant densities.
    #[inline]
    pub fn pressure_at(&self, y: f64, z: f64) -> f64 {
        let p = match self.pressure.law {
            PressureLaw::Uniform => 1.0,
            PressureLaw::Hydrostatic => match self.common_density() {
                Some(1.0) => self.cell.height_cm - z,
                Some(rho) => rho * (self.cell.height_cm - z),
                None => self.overburden(y, z),
            },
        };
        self.pressure.scale * p
    }

    /// The density every material shares, or `None` when they differ.
    pub fn common_density(&self) -> Option<f64> {
        self.common_density
    }

    /// ∫_z^H ρ(y, z') dz' (cm, in units of ρ), y in the (possibly mirrored)
    /// frame: the column cut at every region boundary it crosses.
    pub fn overburden(&self, y: f64, z: f64) -> f64 {
        let h = self.cell.height_cm;
        if z >= h {
            return 0.0;
        }
        let yu = self.mirror_sign() * y;
        let mut cuts = vec![z, h];
        let mut cut = |c: f64| {
            if c > z && c < h {
                cuts.push(c);
            }
        };
        for region in &self.layout.regions {
            match region {
                &Region::HalfPlane {
                    phi_deg,
                    surface_y_cm,
                    ..
                } => {
                    // g = y sin φ + z cos φ − (H cos φ + y_t sin φ) = 0; a
                    // vertical interface (cos φ = 0) never cuts a column.
                    let (s, c) = phi_deg.to_radians().sin_cos();
                    if c > 1e-12 {
                        cut(h - (yu - surface_y_cm) * s / c);
                    }
                }
                &Region::Layer {
                    z_min_cm, z_max_cm, ..
                } => {
                    cut(z_min_cm);
                    cut(z_max_cm);
                }
                Region::Polygon { vertices_cm, .. } => {
                    let n = vertices_cm.len();
                    for i in 0..n {
                        let (a, b) = (vertices_cm[i], vertices_cm[(i + 1) % n]);
                        if a[0] == b[0] {
                            if a[0] == yu {
                                cut(a[1]);
                                cut(b[1]);
                            }
                        } else if (a[0].min(b[0])..=a[0].max(b[0])).contains(&yu) {
                            cut(a[1] + (yu - a[0]) * (b[1] - a[1]) / (b[0] - a[0]));
                        }
                    }
                }
            }
        }
        cuts.sort_by(f64::total_cmp);
        cuts.dedup();
        cuts.windows(2)
            .map(|w| {
                let mid = 0.5 * (w[0] + w[1]);
                self.resolved[self.material_at(y, mid)].density * (w[1] - w[0])
            })
            .sum()
    }

    /// The interfaces of the layout clipped to the cell, as segments
    /// ((y0, z0), (y1, z1)) in the (possibly mirrored) frame, for figures.
    pub fn interface_segments(&self) -> Vec<[(f64, f64); 2]> {
        let (w, h) = (self.cell.width_cm, self.cell.height_cm);
        let s = self.mirror_sign();
        let mut out = Vec::new();
        for region in &self.layout.regions {
            match region {
                &Region::HalfPlane {
                    phi_deg,
                    surface_y_cm,
                    ..
                } => {
                    if let Some([a, b]) = clip_interface(phi_deg, surface_y_cm, w, h) {
                        out.push([(s * a.0, a.1), (s * b.0, b.1)]);
                    }
                }
                &Region::Layer {
                    z_min_cm, z_max_cm, ..
                } => {
                    let (lo, hi) = self.cell.y_range();
                    for z in [z_min_cm, z_max_cm] {
                        if z > 0.0 && z < h {
                            out.push([(lo, z), (hi, z)]);
                        }
                    }
                }
                Region::Polygon { vertices_cm, .. } => {
                    // Each edge's part inside the cell, less any part lying
                    // along the cell's boundary (no interface there).
                    let n = vertices_cm.len();
                    for i in 0..n {
                        let (a, b) = (vertices_cm[i], vertices_cm[(i + 1) % n]);
                        let Some([p, q]) =
                            crate::scenario::polygon::clip_segment(a, b, -w / 2.0, w / 2.0, 0.0, h)
                        else {
                            continue;
                        };
                        let on_wall = |k: usize, v: f64| p[k] == v && q[k] == v;
                        if on_wall(0, -w / 2.0)
                            || on_wall(0, w / 2.0)
                            || on_wall(1, 0.0)
                            || on_wall(1, h)
                        {
                            continue;
                        }
                        out.push([(s * p[0], p[1]), (s * q[0], q[1])]);
                    }
                }
            }
        }
        out
    }

    /// Realizations per block: `lattice.redraw_every`, by default
    /// [`DEFAULT_REDRAW_EVERY`]. A block is one point set of the isotropic
    /// lattice, and the unit batches are dealt in (for every lattice kind).
    /// It never depends on N, so realization k is a function of
    /// (scenario, seed, k) alone and runs of different N share prefixes.
    pub fn redraw_every(&self) -> u64 {
        self.lattice.redraw_every.unwrap_or(DEFAULT_REDRAW_EVERY)
    }

    /// Number of evaluation-grid columns (across y) and rows (along z).
    pub fn grid_shape(&self) -> (usize, usize) {
        let ny = (self.cell.width_cm / self.grid.cell_cm).round().max(1.0) as usize;
        let nz = (self.cell.height_cm / self.grid.cell_cm).round().max(1.0) as usize;
        (ny, nz)
    }
}

/// Signed distance to a half-plane interface: positive on the upper side.
/// The interface passes through (y_t, H) with inclination φ, descending toward +y.
pub fn half_plane_g(phi_deg: f64, y_t: f64, h: f64, y: f64, z: f64) -> f64 {
    let (s, c) = phi_deg.to_radians().sin_cos();
    y * s + z * c - (h * c + y_t * s)
}

/// Whether (y, z), y in the unmirrored frame of the layout, lies in
/// `region`; `hp` is a half-plane's point-free terms (`half_plane_g` with
/// them taken out: the same operations, the same bits).
#[inline]
fn region_contains(region: &Region, hp: Option<[f64; 3]>, y: f64, z: f64) -> bool {
    match region {
        &Region::HalfPlane { side, .. } => {
            let [s, c, k] = hp.expect("a half-plane has its terms");
            let g = y * s + z * c - k;
            match side {
                Side::Above => g > 0.0,
                Side::Below => g < 0.0,
            }
        }
        &Region::Layer {
            z_min_cm, z_max_cm, ..
        } => z >= z_min_cm && z < z_max_cm,
        Region::Polygon { vertices_cm, .. } => {
            crate::scenario::polygon::contains(vertices_cm, [y, z])
        }
    }
}

/// The part of a half-plane interface inside the cell [−W/2, W/2] × [0, H].
fn clip_interface(phi_deg: f64, y_t: f64, w: f64, h: f64) -> Option<[(f64, f64); 2]> {
    // Parametrise the line by its direction d = (cos φ, −sin φ) through T = (y_t, H).
    let (s, c) = phi_deg.to_radians().sin_cos();
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for (p, d, lo, hi) in [(y_t, c, -w / 2.0, w / 2.0), (h, -s, 0.0, h)] {
        if d.abs() < 1e-12 {
            if p < lo || p > hi {
                return None;
            }
        } else {
            let (a, b) = ((lo - p) / d, (hi - p) / d);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    (t1 - t0 > 1e-9).then_some([(y_t + t0 * c, h - t0 * s), (y_t + t1 * c, h - t1 * s)])
}

fn apply_override(value: &mut toml::Value, assignment: &str) -> Result<()> {
    let (key, val) = assignment.split_once('=').ok_or_else(|| {
        Error::Usage(format!(
            "--set {assignment}: expected KEY=VALUE, e.g. --set noise.delta=0.3"
        ))
    })?;
    let key = key.trim();
    let val = val.trim();
    let parsed: toml::Value = toml::from_str::<toml::Table>(&format!("v = {val}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(val.to_owned()));
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(Error::Usage(format!("--set {assignment}: empty key part")));
    }
    let mut cur = value;
    for (i, part) in parts.iter().enumerate() {
        let last = i + 1 == parts.len();
        cur = match cur {
            toml::Value::Table(t) => {
                if last {
                    // A material is given by exactly one of friction and
                    // repose_deg: setting one replaces the other.
                    if let ["materials", _, field] = parts.as_slice() {
                        match *field {
                            "friction" => t.remove("repose_deg"),
                            "repose_deg" => t.remove("friction"),
                            _ => None,
                        };
                    }
                    t.insert((*part).to_owned(), parsed);
                    return Ok(());
                }
                t.entry((*part).to_owned())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            }
            toml::Value::Array(a) => {
                let idx: usize = part.parse().map_err(|_| {
                    Error::Usage(format!(
                        "--set {assignment}: `{part}` must be an array index"
                    ))
                })?;
                let len = a.len();
                let slot = a.get_mut(idx).ok_or_else(|| {
                    Error::Usage(format!(
                        "--set {assignment}: index {idx} out of range (array has {len} elements)"
                    ))
                })?;
                if last {
                    *slot = parsed;
                    return Ok(());
                }
                slot
            }
            _ => {
                return Err(Error::Usage(format!(
                    "--set {assignment}: `{}` is not a table",
                    parts[..i].join(".")
                )));
            }
        };
    }
    Ok(())
}

/// Likely unit slips in a (valid) scenario: values that are allowed but
/// far outside what a granular shear cell uses, each as a sentence that names
/// the field, the value and the probable intent. Pure: the caller decides
/// how to show them (the program prints them as warnings).
///
/// ```
/// use shearzone::Scenario;
///
/// let sc = Scenario::preset("refraction", &["materials.glass.friction=26.5".into()])?;
/// let w = shearzone::scenario::unit_warnings(&sc);
/// assert!(w[0].contains("materials.glass.friction = 26.5"));
/// let paper = Scenario::preset("refraction", &[])?;
/// assert!(shearzone::scenario::unit_warnings(&paper).is_empty());
/// # Ok::<(), shearzone::Error>(())
/// ```
pub fn unit_warnings(spec: &ScenarioSpec) -> Vec<String> {
    let mut out = Vec::new();
    for (name, m) in &spec.materials {
        if let Some(mu) = m.friction
            && mu > UNIT_SLIP_FRICTION
        {
            out.push(format!(
                "materials.{name}.friction = {mu}: a friction coefficient above {UNIT_SLIP_FRICTION} is unusual for a granular material (μ = tan θr is about 0.3 to 1); if {mu} is an angle of repose in degrees, write repose_deg = {mu}"
            ));
        }
        if let Some(rho) = m.density
            && spec.pressure.law == PressureLaw::Uniform
            && rho != 1.0
        {
            out.push(format!(
                "materials.{name}.density = {rho} has no effect: pressure.law = \"uniform\" sets p = 1 everywhere (no gravity, no overburden); densities enter through pressure.law = \"hydrostatic\""
            ));
        }
        if let Some(theta) = m.repose_deg
            && theta < UNIT_SLIP_DEGREES
        {
            out.push(format!(
                "materials.{name}.repose_deg = {theta}: an angle of repose below {UNIT_SLIP_DEGREES}° is unusual; if {theta} is a friction coefficient, write friction = {theta} (= {:.1}°)",
                theta.atan().to_degrees()
            ));
        }
    }
    let h = spec.cell.height_cm;
    for (i, r) in spec.layout.regions.iter().enumerate() {
        match *r {
            Region::HalfPlane { phi_deg, .. } if phi_deg < UNIT_SLIP_DEGREES => {
                out.push(format!(
                    "layout.regions[{i}].phi_deg = {phi_deg}: an interface inclined less than {UNIT_SLIP_DEGREES}° is almost horizontal; if {phi_deg} is in radians, write phi_deg = {:.2}",
                    phi_deg.to_degrees()
                ));
            }
            Region::Layer {
                z_min_cm, z_max_cm, ..
            } if z_max_cm > h || z_min_cm < 0.0 => {
                out.push(format!(
                    "layout.regions[{i}]: the layer [{z_min_cm}, {z_max_cm}] cm reaches past the cell [0, {h}] cm (cell.height_cm) and is cut at its edge; check its units"
                ));
            }
            _ => {}
        }
    }
    let (w, h) = (spec.cell.width_cm, spec.cell.height_cm);
    if spec.cell.geometry == Geometry::Axisymmetric {
        // Shallow Couette cells (H ≪ R_out) are the point of the geometry,
        // and width_cm is derived there: no aspect or size warning.
        return out;
    }
    for (field, v, other_field, other) in [
        ("cell.width_cm", w, "cell.height_cm", h),
        ("cell.height_cm", h, "cell.width_cm", w),
    ] {
        if v > UNIT_SLIP_LENGTH_CM {
            out.push(format!(
                "{field} = {v}: a cell larger than {UNIT_SLIP_LENGTH_CM} cm; lengths are in \
                 centimetres (if {v} is in mm, write {})",
                v / 10.0
            ));
        } else if v > UNIT_SLIP_ASPECT * other {
            // One side in mm and the other in cm (W = 42 beside H = 4.5).
            out.push(format!(
                "{field} = {v} is {:.1} times {other_field} = {other}; lengths are in \
                 centimetres (if {v} is in mm, write {})",
                v / other,
                v / 10.0
            ));
        }
    }
    out
}

/// [`unit_warnings`]: a cell side more than this many times the other is
/// likely in other units.
pub const UNIT_SLIP_ASPECT: f64 = 5.0;

/// [`unit_warnings`]: a friction coefficient above this is likely an angle.
pub const UNIT_SLIP_FRICTION: f64 = 2.0;
/// [`unit_warnings`]: an angle (repose, inclination) below this many degrees
/// is likely a friction coefficient or radians.
pub const UNIT_SLIP_DEGREES: f64 = 2.0;
/// [`unit_warnings`]: a cell side above this (cm) is likely in millimetres.
pub const UNIT_SLIP_LENGTH_CM: f64 = 100.0;

fn check_finite(field: &str, v: f64) -> Result<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(Error::scenario(field, v, "a finite number"))
    }
}

/// Validates every section in dependency order (cell, lattice, materials and
/// layout, pressure and noise, ensemble, grid) and seals the result.
fn validate(mut spec: ScenarioSpec) -> Result<Scenario> {
    validate_name(&spec.name)?;
    validate_cell(&mut spec.cell)?;
    validate_lattice(&spec.lattice, &spec.cell)?;
    // Recorded, so that scenario.toml reproduces the run even if the default
    // ever changes.
    spec.lattice
        .redraw_every
        .get_or_insert(DEFAULT_REDRAW_EVERY);
    let resolved = resolve_materials(&spec.materials)?;
    let (base_id, region_ids) = validate_layout(&spec.layout, &spec.cell, &resolved)?;
    validate_pressure(&spec.pressure)?;
    validate_noise(&spec.noise)?;
    validate_ensemble(&spec.ensemble)?;
    validate_grid(&spec.grid, &spec.cell, spec.ensemble.batches)?;
    let m = spec.snell.margin_cm;
    // The margin applies to interfaces; an axisymmetric cell has no Snell fit,
    // and its shallow cells (H/R_s = 0.1) are thinner than twice the default.
    let margin_max = if spec.cell.is_axisymmetric() {
        f64::INFINITY
    } else {
        spec.cell.height_cm / 2.0
    };
    if !(m.is_finite() && m >= 0.0 && m < margin_max) {
        return Err(Error::scenario(
            "snell.margin_cm",
            m,
            format!(
                "a margin in [0, {:.4}) cm (half the cell height)",
                spec.cell.height_cm / 2.0
            ),
        ));
    }
    let h = spec.cell.height_cm;
    let half_planes = spec
        .layout
        .regions
        .iter()
        .map(|r| match r {
            &Region::HalfPlane {
                phi_deg,
                surface_y_cm,
                ..
            } => {
                let (s, c) = phi_deg.to_radians().sin_cos();
                Some([s, c, h * c + surface_y_cm * s])
            }
            _ => None,
        })
        .collect();
    let first = resolved.first().map_or(1.0, |m| m.density);
    let common_density = resolved.iter().all(|m| m.density == first).then_some(first);
    Ok(Scenario {
        spec,
        resolved,
        base_id,
        region_ids,
        half_planes,
        common_density,
    })
}

/// `name`: a label, never a path. It names the default output folder
/// (`results/<name>`), so it is 1–100 characters of `[A-Za-z0-9._-]` and does
/// not start with a dot (no `..`, no hidden folders, no separators).
fn validate_name(name: &str) -> Result<()> {
    let ok = !name.is_empty()
        && name.len() <= 100
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(Error::scenario(
            "name",
            format!("{name:?}"),
            "a label of 1 to 100 characters from A-Z a-z 0-9 . _ - that does not start \
             with a dot (it names the folder results/<name>; use --out for a path)",
        ))
    }
}

/// `[cell]` of an axisymmetric cell: both radii given, 0 < R_s < R_out
/// <= 10 m, no planar-only key; then sets the derived `width_cm` (= R_out)
/// and `split_cm` (= R_s).
fn validate_axisymmetric(cell: &mut Cell) -> Result<()> {
    let need = |field: &str, v: Option<f64>| {
        v.ok_or_else(|| {
            Error::scenario(
                field,
                "missing",
                "a length in cm: geometry = \"axisymmetric\" needs cell.outer_radius_cm, \
                 cell.split_radius_cm and cell.height_cm",
            )
        })
    };
    let r_out = need("cell.outer_radius_cm", cell.outer_radius_cm)?;
    let r_s = need("cell.split_radius_cm", cell.split_radius_cm)?;
    check_finite("cell.outer_radius_cm", r_out)?;
    check_finite("cell.split_radius_cm", r_s)?;
    if !(r_out > 0.0 && r_out <= 1000.0) {
        return Err(Error::scenario(
            "cell.outer_radius_cm",
            r_out,
            "an outer radius in (0, 1000] cm",
        ));
    }
    if !(r_s > 0.0 && r_s < r_out) {
        return Err(Error::scenario(
            "cell.split_radius_cm",
            r_s,
            format!("a split radius in (0, {r_out}) cm (inside cell.outer_radius_cm)"),
        ));
    }
    if cell.mirror {
        return Err(Error::scenario(
            "cell.mirror",
            true,
            "false for geometry = \"axisymmetric\" (the axis is at r = 0; a planar-only key)",
        ));
    }
    if let Some(e) = cell.exit_cm {
        return Err(Error::scenario(
            "cell.exit_cm",
            e,
            "no fixed exit for geometry = \"axisymmetric\" (its sinks are the free surface \
             and the axis; a planar-only key)",
        ));
    }
    cell.width_cm = r_out;
    cell.split_cm = r_s;
    Ok(())
}

/// TOML keys of `[cell]` that an axisymmetric cell derives and so refuses.
const AXISYMMETRIC_DERIVED: [(&str, &str); 2] = [
    ("width_cm", "cell.outer_radius_cm"),
    ("split_cm", "cell.split_radius_cm"),
];

/// Refuses a written `cell.width_cm` or `cell.split_cm` beside
/// `cell.geometry = "axisymmetric"` (validation derives both from the radii,
/// so a given value would be silently replaced).
fn check_cell_keys(value: &toml::Value) -> Result<()> {
    let Some(cell) = value.get("cell").and_then(|c| c.as_table()) else {
        return Ok(());
    };
    if cell.get("geometry").and_then(|g| g.as_str()) != Some("axisymmetric") {
        return Ok(());
    }
    for (key, instead) in AXISYMMETRIC_DERIVED {
        if let Some(v) = cell.get(key) {
            return Err(Error::scenario(
                format!("cell.{key}"),
                v.to_string(),
                format!(
                    "no cell.{key} with geometry = \"axisymmetric\" (a planar-only key): \
                     give {instead}"
                ),
            ));
        }
    }
    Ok(())
}

/// `[cell]`: a finite width and height of at most 10 m (axisymmetric: the
/// radii, see [`validate_axisymmetric`]).
fn validate_cell(cell: &mut Cell) -> Result<()> {
    match cell.geometry {
        Geometry::Axisymmetric => validate_axisymmetric(cell)?,
        Geometry::Planar => {
            if cell.width_cm.is_nan() {
                return Err(Error::scenario(
                    "cell.width_cm",
                    "missing",
                    "a width in (0, 1000] cm (required for geometry = \"planar\")",
                ));
            }
            for (field, v) in [
                ("cell.outer_radius_cm", cell.outer_radius_cm),
                ("cell.split_radius_cm", cell.split_radius_cm),
            ] {
                if let Some(v) = v {
                    return Err(Error::scenario(
                        field,
                        v,
                        "no radius for geometry = \"planar\" (an axisymmetric-only key; \
                         set cell.geometry = \"axisymmetric\")",
                    ));
                }
            }
        }
    }
    check_finite("cell.width_cm", cell.width_cm)?;
    check_finite("cell.height_cm", cell.height_cm)?;
    check_finite("cell.split_cm", cell.split_cm)?;
    if !(cell.width_cm > 0.0 && cell.width_cm <= 1000.0) {
        return Err(Error::scenario(
            "cell.width_cm",
            cell.width_cm,
            "a width in (0, 1000] cm",
        ));
    }
    if !(cell.height_cm > 0.0 && cell.height_cm <= 1000.0) {
        return Err(Error::scenario(
            "cell.height_cm",
            cell.height_cm,
            "a height in (0, 1000] cm",
        ));
    }
    Ok(())
}

/// Nodes a lattice of spacing `a` has in a `w` × `h` cell, roughly (the
/// isotropic one has ~1.2 per a², plus the boundary nodes).
pub(crate) fn estimated_nodes(w: f64, h: f64, a: f64) -> f64 {
    w * h / (a * a) * 1.2 + 2.0 * (w + h) / a
}

/// `[lattice]`, and the split, which must sit at least one spacing inside
/// the walls. The node count is bounded here (a property of the scenario);
/// whether it fits this machine's memory is the run's pre-flight.
fn validate_lattice(lat: &LatticeSpec, cell: &Cell) -> Result<()> {
    let (w, h) = (cell.width_cm, cell.height_cm);
    check_finite("lattice.spacing_cm", lat.spacing_cm)?;
    let a = lat.spacing_cm;
    let min_side = w.min(h);
    if !(a > 0.0 && a <= min_side / 4.0) {
        return Err(Error::scenario(
            "lattice.spacing_cm",
            a,
            format!(
                "a spacing in (0, {:.4}] cm (a quarter of the smaller cell side)",
                min_side / 4.0
            ),
        ));
    }
    let nodes = estimated_nodes(w, h, a);
    if nodes > MAX_NODES {
        return Err(Error::scenario(
            "lattice.spacing_cm",
            a,
            format!(
                "a spacing giving at most {MAX_NODES:.0e} nodes: this one gives about {nodes:.3e} \
                 (about {:.1} GiB per lattice)",
                lattice_bytes(nodes, lat.kind) / 2f64.powi(30)
            ),
        ));
    }
    if lat.redraw_every == Some(0) {
        return Err(Error::scenario(
            "lattice.redraw_every",
            0,
            "at least 1 realization per point set",
        ));
    }
    if cell.geometry == Geometry::Axisymmetric {
        let r_s = cell.split_cm;
        if !(r_s >= a && r_s <= w - a) {
            return Err(Error::scenario(
                "cell.split_radius_cm",
                r_s,
                format!(
                    "a split radius at least one lattice spacing from the axis and the outer \
                     wall: {a} <= R_s <= {:.4} cm",
                    w - a
                ),
            ));
        }
        // A regular lattice has its columns at R_s + i·a: they reach the
        // axis only when R_s is a whole number of spacings.
        let steps = r_s / a;
        if lat.kind != LatticeKind::Isotropic && (steps - steps.round()).abs() > 1e-6 {
            return Err(Error::scenario(
                "lattice.spacing_cm",
                a,
                format!(
                    "a spacing that divides cell.split_radius_cm = {r_s} for lattice.kind = \
                     \"{}\" (its columns must reach the axis r = 0; R_s / a = {steps:.4}), \
                     or lattice.kind = \"isotropic\"",
                    lat.kind.name()
                ),
            ));
        }
    } else if cell.split_cm.abs() > w / 2.0 - a {
        return Err(Error::scenario(
            "cell.split_cm",
            cell.split_cm,
            format!(
                "a split inside the cell, at least one lattice spacing from the walls: |split| <= {:.4} cm",
                w / 2.0 - a
            ),
        ));
    }
    if let Some(e) = cell.exit_cm {
        check_finite("cell.exit_cm", e)?;
        if e.abs() > w / 2.0 - a {
            return Err(Error::scenario(
                "cell.exit_cm",
                e,
                format!(
                    "an exit inside the cell, at least one lattice spacing from the walls: |exit| <= {:.4} cm",
                    w / 2.0 - a
                ),
            ));
        }
    }
    Ok(())
}

/// `[materials]`: each has exactly one of a positive friction or an angle of
/// repose in (0, 90)°; resolved to μ, sorted by name.
fn resolve_materials(materials: &BTreeMap<String, MaterialSpec>) -> Result<Vec<Material>> {
    if materials.is_empty() {
        return Err(Error::scenario(
            "materials",
            "{}",
            "at least one material, e.g. [materials.glass] repose_deg = 21.9",
        ));
    }
    let mut resolved = Vec::new();
    for (name, spec) in materials {
        let friction = match (spec.friction, spec.repose_deg) {
            (Some(mu), None) => {
                if !(mu.is_finite() && mu > 0.0) {
                    return Err(Error::scenario(
                        format!("materials.{name}.friction"),
                        mu,
                        "a friction coefficient > 0",
                    ));
                }
                mu
            }
            (None, Some(theta)) => {
                if !(theta.is_finite() && theta > 0.0 && theta < 90.0) {
                    return Err(Error::scenario(
                        format!("materials.{name}.repose_deg"),
                        theta,
                        "an angle of repose in (0, 90) degrees",
                    ));
                }
                theta.to_radians().tan()
            }
            (Some(_), Some(_)) => {
                return Err(Error::scenario(
                    format!("materials.{name}"),
                    "friction and repose_deg",
                    "exactly one of `friction` or `repose_deg`",
                ));
            }
            (None, None) => {
                return Err(Error::scenario(
                    format!("materials.{name}"),
                    "{}",
                    "exactly one of `friction` or `repose_deg`",
                ));
            }
        };
        let density = spec.density.unwrap_or(1.0);
        if !(density.is_finite() && (MIN_DENSITY..=MAX_DENSITY).contains(&density)) {
            return Err(Error::scenario(
                format!("materials.{name}.density"),
                density,
                format!(
                    "a bulk density > 0 in [{MIN_DENSITY:e}, {MAX_DENSITY:e}] (relative units: \
                     only ratios between materials change a path; default 1)"
                ),
            ));
        }
        resolved.push(Material {
            name: name.clone(),
            friction,
            density,
        });
    }
    Ok(resolved)
}

/// Smallest accepted `materials.NAME.density` (relative units).
pub const MIN_DENSITY: f64 = 1e-6;
/// Largest accepted `materials.NAME.density`: with [`MIN_DENSITY`], twelve
/// decades, like `pressure.scale`, so that every f32 bond cost stays finite
/// and positive.
pub const MAX_DENSITY: f64 = 1e6;

/// `[layout]`: the base and every region name a defined material; a
/// half-plane interface passes through the cell, a layer overlaps it.
/// Returns the material ids of the base and of each region.
fn validate_layout(
    layout: &Layout,
    cell: &Cell,
    resolved: &[Material],
) -> Result<(usize, Vec<usize>)> {
    let (w, h) = (cell.width_cm, cell.height_cm);
    let lookup = |field: String, name: &str| -> Result<usize> {
        resolved.iter().position(|m| m.name == name).ok_or_else(|| {
            Error::scenario(
                field,
                format!("\"{name}\""),
                format!(
                    "a material defined under [materials]: {}",
                    resolved
                        .iter()
                        .map(|m| m.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })
    };
    let base_id = lookup("layout.base".into(), &layout.base)?;
    let mut region_ids = Vec::new();
    for (i, region) in layout.regions.iter().enumerate() {
        let field = |f: &str| format!("layout.regions[{i}].{f}");
        region_ids.push(lookup(field("material"), region.material())?);
        if cell.geometry == Geometry::Axisymmetric && !matches!(region, Region::Layer { .. }) {
            return Err(Error::scenario(
                field("kind"),
                match region {
                    Region::HalfPlane { .. } => "\"half_plane\"",
                    _ => "\"polygon\"",
                },
                "\"layer\" for geometry = \"axisymmetric\" (half planes and polygons are \
                 not supported in the (r, z) cross-section yet)",
            ));
        }
        match region {
            &Region::HalfPlane {
                phi_deg,
                surface_y_cm,
                ..
            } => {
                if !(phi_deg.is_finite() && phi_deg > 0.0 && phi_deg <= 90.0) {
                    return Err(Error::scenario(
                        field("phi_deg"),
                        phi_deg,
                        "an inclination in (0, 90] degrees (mirror the cell for the other orientation)",
                    ));
                }
                check_finite(&field("surface_y_cm"), surface_y_cm)?;
                let corners = [(-w / 2.0, 0.0), (w / 2.0, 0.0), (-w / 2.0, h), (w / 2.0, h)];
                let g: Vec<f64> = corners
                    .iter()
                    .map(|&(y, z)| half_plane_g(phi_deg, surface_y_cm, h, y, z))
                    .collect();
                let crosses = g.iter().any(|&v| v > 1e-9) && g.iter().any(|&v| v < -1e-9);
                if !crosses {
                    return Err(Error::scenario(
                        field("surface_y_cm"),
                        surface_y_cm,
                        format!(
                            "an interface that passes through the cell; with phi = {phi_deg} deg \
                             the line through (surface_y, H) misses [-W/2, W/2] x [0, H]"
                        ),
                    ));
                }
            }
            &Region::Layer {
                z_min_cm, z_max_cm, ..
            } => {
                check_finite(&field("z_min_cm"), z_min_cm)?;
                check_finite(&field("z_max_cm"), z_max_cm)?;
                if !(z_min_cm < z_max_cm && z_max_cm > 0.0 && z_min_cm < h) {
                    return Err(Error::scenario(
                        field("z_max_cm"),
                        z_max_cm,
                        format!("z_min_cm < z_max_cm and a layer that overlaps [0, {h}] cm"),
                    ));
                }
            }
            Region::Polygon { vertices_cm, .. } => validate_polygon(vertices_cm, &field, w, h)?,
        }
    }
    Ok((base_id, region_ids))
}

/// A polygon region: 3 to [`MAX_POLYGON_VERTICES`] finite vertices forming a
/// simple polygon (no edges touching or crossing except neighbours at their
/// shared vertex), with some area inside the cell.
fn validate_polygon(v: &[[f64; 2]], field: &dyn Fn(&str) -> String, w: f64, h: f64) -> Result<()> {
    let n = v.len();
    if !(3..=MAX_POLYGON_VERTICES).contains(&n) {
        return Err(Error::scenario(
            field("vertices_cm"),
            format!("{n} vertices"),
            format!("3 to {MAX_POLYGON_VERTICES} vertices [y, z] (cm)"),
        ));
    }
    for (k, p) in v.iter().enumerate() {
        for (c, x) in p.iter().enumerate() {
            check_finite(&field(&format!("vertices_cm[{k}][{c}]")), *x)?;
        }
    }
    if let Some(why) = crate::scenario::polygon::simplicity_error(v) {
        return Err(Error::scenario(
            field("vertices_cm"),
            why,
            "a simple polygon: edges meet only their neighbours, at the shared vertex",
        ));
    }
    let inside = crate::scenario::polygon::clip_to_rect(v, -w / 2.0, w / 2.0, 0.0, h);
    let area = crate::scenario::polygon::signed_area2(&inside).abs() / 2.0;
    if area <= 1e-12 * w * h {
        return Err(Error::scenario(
            field("vertices_cm"),
            format!("a polygon with {:.3e} cm² inside the cell", area),
            format!(
                "a polygon that overlaps the cell [{}, {}] x [0, {h}] cm (it is clipped to the cell)",
                -w / 2.0,
                w / 2.0
            ),
        ));
    }
    Ok(())
}

/// `[pressure]`: a positive overall factor within twelve decades of 1.
fn validate_pressure(pressure: &Pressure) -> Result<()> {
    let ps = pressure.scale;
    if !(ps.is_finite() && ps > 0.0 && (1e-12..=1e12).contains(&ps)) {
        return Err(Error::scenario(
            "pressure.scale",
            ps,
            "a positive factor in [1e-12, 1e12]",
        ));
    }
    Ok(())
}

/// `[noise]`: Δ in (0, 1), also after rounding to f32, so that every ξ > 0.
fn validate_noise(noise: &Noise) -> Result<()> {
    let delta = noise.delta;
    if !(delta.is_finite() && delta > 0.0 && delta < 1.0 && (delta as f32) < 1.0) {
        return Err(Error::scenario(
            "noise.delta",
            delta,
            "a fluctuation amplitude in (0, 1)",
        ));
    }
    Ok(())
}

/// `[ensemble]`: at least one realization, 1 to 1000 batches.
fn validate_ensemble(ens: &EnsembleSpec) -> Result<()> {
    if ens.realizations == 0 {
        return Err(Error::scenario(
            "ensemble.realizations",
            0,
            "at least 1 realization",
        ));
    }
    if ens.batches == 0 {
        return Err(Error::scenario(
            "ensemble.batches",
            0,
            "at least 1 batch (at most one per realization)",
        ));
    }
    if ens.batches > 1000 {
        return Err(Error::scenario(
            "ensemble.batches",
            ens.batches,
            "at most 1000 batches",
        ));
    }
    Ok(())
}

/// `[grid]`: at most 4096 cells per side and at most half the smaller cell
/// side per cell; the per-batch accumulators stay within 2 GiB.
fn validate_grid(g: &GridSpec, cell: &Cell, batches: u32) -> Result<()> {
    let (w, h) = (cell.width_cm, cell.height_cm);
    let min_side = w.min(h);
    check_finite("grid.cell_cm", g.cell_cm)?;
    if !(g.cell_cm > 0.0 && w / g.cell_cm <= 4096.0 && h / g.cell_cm <= 4096.0) {
        return Err(Error::scenario(
            "grid.cell_cm",
            g.cell_cm,
            format!(
                "a cell size > 0 giving at most 4096 cells per side (>= {:.4} cm here)",
                w.max(h) / 4096.0
            ),
        ));
    }
    if g.cell_cm > min_side / 2.0 {
        return Err(Error::scenario(
            "grid.cell_cm",
            g.cell_cm,
            format!(
                "at most half the smaller cell side ({:.4} cm)",
                min_side / 2.0
            ),
        ));
    }
    let cells = (w / g.cell_cm).round().max(1.0) * (h / g.cell_cm).round().max(1.0);
    let acc_bytes = f64::from(batches) * cells * 8.0;
    if acc_bytes > 2f64.powi(31) {
        return Err(Error::scenario(
            "ensemble.batches",
            batches,
            format!(
                "fewer batches or a coarser grid: {batches} batches x {cells} cells of accumulators \
                 need {:.1} GiB, at most 2 GiB allowed",
                acc_bytes / 2f64.powi(30)
            ),
        ));
    }
    Ok(())
}

/// Rough bytes per lattice (graph, per-thread scratch, crossing tables).
pub(crate) fn lattice_bytes(nodes: f64, kind: LatticeKind) -> f64 {
    let bonds_per_node = match kind {
        LatticeKind::Isotropic => 9.5,
        LatticeKind::Triangular12 => 6.0,
        LatticeKind::Square8 => 4.0,
        LatticeKind::Square16 => 8.0,
        LatticeKind::Square32 => 16.0,
    };
    // positions 16 B, CSR offsets, distances, heap: ~48 B per node; per bond:
    // endpoints, two CSR entries, base cost, weight, crossings: ~48 B. The
    // isotropic builder keeps the triangulation alive too (~200 B per node).
    let extra = if kind == LatticeKind::Isotropic {
        200.0
    } else {
        0.0
    };
    nodes * (48.0 + extra + bonds_per_node * 48.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The batch evaluator of the lattice builder gives the per-point
    /// functions' bits: every preset, and layers, mirrors, a uniform
    /// pressure and densities that differ (the overburden integral).
    #[test]
    fn friction_pressure_at_gives_the_per_point_bits() {
        use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
        let layers = "layout.regions=[{ kind = \"layer\", material = \"corundum\", z_min_cm = 1.0, z_max_cm = 2.0 }, { kind = \"layer\", material = \"glass\", z_min_cm = 1.5, z_max_cm = 3.0 }]";
        let mut cases: Vec<(&str, Vec<String>)> =
            PRESETS.iter().map(|p| (p.0, Vec::new())).collect();
        cases.extend([
            ("refraction", vec![layers.to_string()]),
            ("refraction", vec!["cell.mirror=true".to_string()]),
            ("lens", vec!["cell.mirror=true".to_string()]),
            ("refraction", vec!["pressure.law=\"uniform\"".to_string()]),
            (
                "deflection",
                vec!["materials.corundum.density=1.6".to_string()],
            ),
        ]);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
        for (preset, sets) in cases {
            let sc = Scenario::preset(preset, &sets).unwrap();
            let (lo, hi) = sc.cell.y_range();
            let h = sc.cell.height_cm;
            let points: Vec<[f64; 2]> = (0..4000)
                .map(|_| [rng.random_range(lo..hi), rng.random_range(0.0..h)])
                .collect();
            let (mut ids, mut mu_p, mut factor) = (Vec::new(), Vec::new(), Vec::new());
            sc.friction_pressure_at(&points, &mut ids, &mut mu_p, &mut factor);
            for (i, &[y, z]) in points.iter().enumerate() {
                let want = sc.friction_at(y, z) * sc.pressure_at(y, z);
                assert_eq!(
                    mu_p[i].to_bits(),
                    want.to_bits(),
                    "{preset} {sets:?} at {y} {z}"
                );
                assert_eq!(ids[i], sc.material_at(y, z));
                assert_eq!(factor[i].to_bits(), sc.cell.geometric_factor(y).to_bits());
            }
        }
    }

    #[test]
    fn a_name_is_a_label_never_a_path() {
        for bad in [
            "../../victim",
            "a/b",
            ".hidden",
            "",
            "x y",
            "ü",
            "..",
            "/abs",
        ] {
            let e = Scenario::preset("homogeneous", &[format!("name={bad:?}")]).unwrap_err();
            assert!(e.to_string().contains("`name`"), "{bad:?}: {e}");
        }
        for good in ["run-1", "phi_74.5", "A.b-c_d"] {
            let s = Scenario::preset("homogeneous", &[format!("name={good:?}")]).unwrap();
            assert_eq!(s.name, good);
        }
    }

    #[test]
    fn presets_validate_and_round_trip() {
        for (name, _, _) in PRESETS {
            let s = Scenario::preset(name, &[]).unwrap();
            let again = Scenario::from_toml(&s.to_toml(), None, &[]).unwrap();
            assert_eq!(s, again, "{name}");
        }
    }

    #[test]
    fn overrides_patch_nested_values() {
        let s = Scenario::preset(
            "refraction",
            &[
                "noise.delta=0.3".into(),
                "layout.regions.0.phi_deg=60".into(),
                "lattice.kind=square8".into(),
            ],
        )
        .unwrap();
        assert_eq!(s.noise.delta, 0.3);
        assert_eq!(s.lattice.kind, LatticeKind::Square8);
        assert!(
            matches!(s.layout.regions[0], Region::HalfPlane { phi_deg, .. } if phi_deg == 60.0)
        );
    }

    #[test]
    fn a_fixed_exit_must_lie_inside_the_cell() {
        let ok = Scenario::preset("fermat", &[]).unwrap();
        assert_eq!(ok.cell.exit_cm, Some(1.6));
        assert_eq!(ok.exit_y(), Some(1.6));
        let m = Scenario::preset("fermat", &["cell.mirror=true".into()]).unwrap();
        assert_eq!(m.exit_y(), Some(-1.6));
        for bad in ["cell.exit_cm=2.1", "cell.exit_cm=-3", "cell.exit_cm=nan"] {
            let e = Scenario::preset("fermat", &[bad.into()]).unwrap_err();
            assert!(e.to_string().contains("cell.exit_cm"), "{bad}: {e}");
        }
        // The key round-trips through scenario.toml, and is absent when unset.
        assert!(ok.to_toml().contains("exit_cm = 1.6"));
        let free = Scenario::preset("refraction", &[]).unwrap();
        assert!(!free.to_toml().contains("exit_cm"));
    }

    #[test]
    fn setting_friction_replaces_repose_and_the_other_way_round() {
        let s = Scenario::preset("refraction", &["materials.glass.friction=0.55".into()]).unwrap();
        let glass = &s.materials["glass"];
        assert_eq!((glass.friction, glass.repose_deg), (Some(0.55), None));
        let glass_id = s.resolved().iter().position(|m| m.name == "glass").unwrap();
        assert_eq!(s.resolved()[glass_id].friction, 0.55);
        let back = s
            .with_overrides(&["materials.glass.repose_deg=30".into()])
            .unwrap();
        let glass = &back.materials["glass"];
        assert_eq!((glass.friction, glass.repose_deg), (None, Some(30.0)));
        assert!((back.resolved()[glass_id].friction - 30f64.to_radians().tan()).abs() < 1e-15);
        // Other keys of a material are untouched, and a table written with
        // both is still refused.
        let text = preset_text("refraction")
            .unwrap()
            .replace("[materials.glass]", "[materials.glass]\nfriction = 0.4");
        let e = Scenario::from_toml(&text, None, &[]).unwrap_err();
        assert!(e.to_string().contains("exactly one of"), "{e}");
    }

    #[test]
    fn unit_slips_are_warned_about_one_by_one() {
        let base = Scenario::preset("refraction", &[]).unwrap();
        assert!(unit_warnings(&base).is_empty());
        let one = |set: &str, expect: &[&str]| {
            let sc = base.with_overrides(&[set.into()]).unwrap();
            let w = unit_warnings(&sc);
            assert_eq!(w.len(), 1, "{set}: {w:?}");
            for e in expect {
                assert!(w[0].contains(e), "{set}: {:?} lacks {e:?}", w[0]);
            }
        };
        one(
            "materials.glass.friction=26.5",
            &["materials.glass.friction = 26.5", "repose_deg = 26.5"],
        );
        one(
            "materials.glass.repose_deg=0.38",
            &["repose_deg = 0.38", "friction = 0.38", "20.8°"],
        );
        one(
            "layout.regions.0.phi_deg=1.4",
            &["phi_deg = 1.4", "radians", "80.21"],
        );
        one("cell.width_cm=150", &["cell.width_cm = 150", "write 15)"]);
        one(
            "cell.width_cm=42",
            &[
                "cell.width_cm = 42 is 9.3 times cell.height_cm = 4.5",
                "write 4.2)",
            ],
        );
        // At the thresholds nothing is said.
        for ok in [
            "materials.glass.friction=2",
            "materials.glass.repose_deg=2",
            "layout.regions.0.phi_deg=2",
            "cell.width_cm=22.5",
        ] {
            let sc = base.with_overrides(&[ok.into()]).unwrap();
            assert!(unit_warnings(&sc).is_empty(), "{ok}");
        }
        let layered = base
            .derive(|s| {
                s.layout.regions.push(Region::Layer {
                    material: "glass".into(),
                    z_min_cm: 1.0,
                    z_max_cm: s.cell.height_cm + 5.0,
                })
            })
            .unwrap();
        let w = unit_warnings(&layered);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].contains("layout.regions[1]") && w[0].contains("reaches past"),
            "{w:?}"
        );
    }

    #[test]
    fn densities_default_to_one_and_are_validated() {
        let sc = Scenario::preset("refraction", &[]).unwrap();
        assert!(sc.resolved().iter().all(|m| m.density == 1.0));
        assert_eq!(sc.common_density(), Some(1.0));
        // Unset densities are not written; a set one round-trips.
        assert!(!sc.to_toml().contains("density"));
        let d = Scenario::preset("refraction", &["materials.corundum.density=1.6".into()]).unwrap();
        assert!(d.to_toml().contains("density = 1.6"));
        assert_eq!(Scenario::from_toml(&d.to_toml(), None, &[]).unwrap(), d);
        assert_eq!(d.common_density(), None);
        // Setting the friction keeps the density.
        let f = d
            .with_overrides(&["materials.corundum.friction=0.7".into()])
            .unwrap();
        assert_eq!(f.materials["corundum"].density, Some(1.6));
        for bad in ["0", "-1", "nan", "inf", "1e7", "1e-7"] {
            let e = Scenario::preset("refraction", &[format!("materials.glass.density={bad}")])
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("materials.glass.density") && e.contains("bulk density > 0"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn overburden_is_one_h_minus_z_bit_for_bit_with_unit_densities() {
        for preset in ["refraction", "deflection", "lens", "homogeneous"] {
            let grav = "pressure.law=\"hydrostatic\"".to_string();
            let sc = Scenario::preset(preset, std::slice::from_ref(&grav)).unwrap();
            let mut set: Vec<String> = sc
                .materials
                .keys()
                .map(|k| format!("materials.{k}.density=1.0"))
                .collect();
            set.push(grav);
            let ones = Scenario::preset(preset, &set).unwrap();
            for (y, z) in [(0.3, 1.2), (-1.7, 0.01), (1.9, 4.4), (0.0, 0.0)] {
                let want = sc.cell.height_cm - z;
                assert_eq!(sc.pressure_at(y, z).to_bits(), want.to_bits());
                assert_eq!(ones.pressure_at(y, z).to_bits(), want.to_bits());
                // The general integral agrees to rounding.
                assert!((sc.overburden(y, z) - want).abs() < 1e-12, "{preset}");
            }
        }
    }

    #[test]
    fn overburden_of_a_layer_is_exact() {
        // Glass base (ρ = 1) with a corundum layer 1 <= z < 2.5 of ρ = 1.6 and
        // pressure.scale = 2: above the layer 2(H − z); inside it
        // 2[1.6 (2.5 − z) + (4.5 − 2.5)]; below it 2[(1 − z) + 1.6·1.5 + 2].
        let sc = Scenario::preset(
            "homogeneous",
            &[
                "materials.corundum={ repose_deg = 33.2, density = 1.6 }".into(),
                "layout.regions=[{ kind = \"layer\", material = \"corundum\", z_min_cm = 1.0, z_max_cm = 2.5 }]".into(),
                "pressure.scale=2".into(),
            ],
        )
        .unwrap();
        let p = |z: f64| sc.pressure_at(0.3, z);
        assert!((p(3.0) - 2.0 * 1.5).abs() < 1e-12);
        assert!((p(2.0) - 2.0 * (1.6 * 0.5 + 2.0)).abs() < 1e-12);
        assert!((p(0.5) - 2.0 * (0.5 + 1.6 * 1.5 + 2.0)).abs() < 1e-12);
        assert!((p(0.0) - 2.0 * (1.0 + 2.4 + 2.0)).abs() < 1e-12);
        assert_eq!(p(4.5), 0.0);
        // Uniform pressure ignores densities.
        let u = sc
            .with_overrides(&["pressure.law=\"uniform\"".into()])
            .unwrap();
        assert_eq!(u.pressure_at(0.3, 0.5), 2.0);
    }

    #[test]
    fn overburden_of_an_inclined_half_plane_and_a_polygon_is_exact() {
        // Refraction cell, corundum (below) ρ = 1.6, glass (above) ρ = 1.
        let sc =
            Scenario::preset("refraction", &["materials.corundum.density=1.6".into()]).unwrap();
        let h = 4.5;
        let zi = |y: f64| h - y * 74f64.to_radians().tan();
        // Right of T, below the interface: corundum up to z_I, glass above.
        for (y, z) in [(0.5, 1.0), (1.0, 0.2), (0.2, 3.0)] {
            let want = 1.6 * (zi(y) - z) + (h - zi(y));
            assert!((sc.pressure_at(y, z) - want).abs() < 1e-12, "({y}, {z})");
        }
        // Above the interface: glass only; left of T: corundum only.
        assert!((sc.pressure_at(1.0, 2.0) - 2.5).abs() < 1e-12);
        assert!((sc.pressure_at(-1.0, 2.0) - 1.6 * 2.5).abs() < 1e-12);
        // Mirrored, the same column sits at −y.
        let m = sc.with_overrides(&["cell.mirror=true".into()]).unwrap();
        assert_eq!(m.pressure_at(-0.5, 1.0), sc.pressure_at(0.5, 1.0));
        // A triangle (0, 1), (2, 1), (0, 3) of ρ = 3 in glass: at y = 0.5 its
        // column runs from z = 1 to 2.5 (the hypotenuse z = 3 − y).
        let tri = Scenario::preset(
            "homogeneous",
            &[
                "materials.heavy={ friction = 0.5, density = 3.0 }".into(),
                "layout.regions=[{ kind = \"polygon\", material = \"heavy\", vertices_cm = [[0.0, 1.0], [2.0, 1.0], [0.0, 3.0]] }]".into(),
            ],
        )
        .unwrap();
        assert!((tri.pressure_at(0.5, 0.0) - (1.0 + 3.0 * 1.5 + 2.0)).abs() < 1e-12);
        assert!((tri.pressure_at(0.5, 2.0) - (3.0 * 0.5 + 2.0)).abs() < 1e-12);
        assert!((tri.pressure_at(0.5, 2.8) - 1.7).abs() < 1e-12);
        assert!((tri.pressure_at(-0.5, 0.0) - 4.5).abs() < 1e-12);
    }

    #[test]
    fn densities_with_uniform_pressure_are_warned_about() {
        let sc = Scenario::preset("fermat", &["materials.corundum.density=1.6".into()]).unwrap();
        let w = unit_warnings(&sc);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].contains("materials.corundum.density = 1.6 has no effect"),
            "{w:?}"
        );
        let grav =
            Scenario::preset("refraction", &["materials.corundum.density=1.6".into()]).unwrap();
        assert!(unit_warnings(&grav).is_empty());
    }

    #[test]
    fn refraction_layout_puts_glass_above_the_interface() {
        let s = Scenario::preset("refraction", &[]).unwrap();
        let glass = s.resolved().iter().position(|m| m.name == "glass").unwrap();
        let cor = s
            .resolved()
            .iter()
            .position(|m| m.name == "corundum")
            .unwrap();
        assert_eq!(s.material_at(0.0, 0.01), cor);
        // The interface descends toward +y from (0, H): glass fills the upper
        // right, corundum reaches the surface at y < 0.
        assert_eq!(s.material_at(1.0, 4.4), glass);
        assert_eq!(s.material_at(-1.0, 4.4), cor);
        assert_eq!(s.material_at(2.0, 0.5), glass);
        let ratio = s.resolved()[cor].friction / s.resolved()[glass].friction;
        assert!((ratio - 1.628).abs() < 0.005, "{ratio}");
    }

    #[test]
    fn mirror_reflects_materials_and_split() {
        let a = Scenario::preset("deflection", &["cell.split_cm=0.3".into()]).unwrap();
        let b = Scenario::preset(
            "deflection",
            &["cell.split_cm=0.3".into(), "cell.mirror=true".into()],
        )
        .unwrap();
        assert_eq!(b.split_y(), -0.3);
        assert_eq!(b.moving(), Moving::Left);
        for &(y, z) in &[(0.5, 1.0), (-1.2, 4.0), (1.9, 0.2)] {
            assert_eq!(a.material_at(y, z), b.material_at(-y, z));
        }
    }

    #[test]
    fn interface_is_clipped_to_the_cell() {
        let s = Scenario::preset("refraction", &[]).unwrap();
        let segs = s.interface_segments();
        assert_eq!(segs.len(), 1);
        let [(y0, z0), (y1, z1)] = segs[0];
        // Meets the surface at y = 0 and the bottom at y = H / tan 74°.
        let yb = 4.5 / 74f64.to_radians().tan();
        let mut ends = [(y0, z0), (y1, z1)];
        ends.sort_by(|p, q| p.1.total_cmp(&q.1));
        assert!((ends[0].0 - yb).abs() < 1e-9 && ends[0].1.abs() < 1e-9);
        assert!(ends[1].0.abs() < 1e-9 && (ends[1].1 - 4.5).abs() < 1e-9);
    }
}
