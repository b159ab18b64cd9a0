//! Lattice: the cell's cross-section as a graph. Nodes carry positions (cm),
//! bonds carry the noise-free cost c0 = μ · p · ℓ evaluated at the bond midpoint,
//! and the adjacency is stored as CSR. The solver never learns which family the
//! graph came from.
//!
//! Conventions every lattice obeys:
//! - the source is the split node (y = split, z = 0), placed exactly;
//! - the sinks are the nodes of the top row z = H, placed exactly, in
//!   increasing y of the unmirrored construction (the exit tie rule picks the
//!   lowest sink rank); with `cell.exit_cm` only the top node nearest to it;
//! - axisymmetric cell (y is r, the axis at r = 0): every axis node above
//!   the bottom is a sink as well (reaching the axis is a free continuation
//!   to the surface), ranked first in increasing z, then the top row in
//!   increasing r; bonds between two axis nodes are removed (they would cost
//!   nothing), so every bond keeps a positive cost
//!   c0 = μ p ℓ (r_mid / R_s)²;
//! - bonds between two top nodes are removed (p = 0 there under gravity, and
//!   they never change which side of the path a point lies on);
//! - every bottom node except the source loses all its bonds, so the slip line
//!   leaves the bottom only at the split;
//! - each bond is stored lower endpoint first (`z[a] <= z[b]`); the rasterizer
//!   uses that orientation for crossing signs.
//!
//! A build runs in two stages: `families.rs` places the nodes of one family
//! and names its candidate bonds (a stencil list, or the Delaunay graph —
//! `delaunay.rs` — whose first and second neighbours are the bonds), and
//! `assemble.rs` turns them into the graph (sinks, the removals above, the
//! CSR, the costs). The scratch arrays of both stages are kept per thread
//! between draws; besides the lattice it returns, a build allocates only
//! the triangulation's working arrays (inside delaunator). The bits of every lattice are frozen by a
//! test (`frozen` below): positions, bonds, costs, CSR, sinks and crossing
//! tables of draws 0–7 of every preset and every family.

mod assemble;
mod delaunay;
mod families;

use std::cell::RefCell;

use crate::scenario::{LatticeKind, Scenario};

/// One CSR adjacency entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Adj {
    /// Neighbour node.
    pub node: u32,
    /// Bond joining the two nodes (index into [`Lattice::bonds`]).
    pub bond: u32,
}

/// A lattice with noise-free bond costs, ready for any solver.
#[derive(Clone, Debug)]
pub struct Lattice {
    /// Family it was built from.
    pub kind: LatticeKind,
    /// Nominal spacing a (cm).
    pub spacing: f64,
    /// Node positions (y, z) in cm.
    pub pos: Vec<[f64; 2]>,
    /// Bond endpoints, lower node first.
    pub bonds: Vec<[u32; 2]>,
    /// Noise-free bond cost c0 = μ p ℓ (f32, > 0).
    pub base_cost: Vec<f32>,
    /// CSR row offsets (len = nodes + 1).
    pub offsets: Vec<u32>,
    /// CSR entries, each row sorted by neighbour index.
    pub adj: Vec<Adj>,
    /// The split node.
    pub source: u32,
    /// Top-row nodes, in tie-break order.
    pub sinks: Vec<u32>,
    /// For each node its rank in `sinks`, or `u32::MAX`.
    pub sink_rank: Vec<u32>,
    /// True when the positions were reflected y → −y (a mirrored scenario).
    pub mirrored: bool,
}

/// Marks a node that is not a sink in [`Lattice::sink_rank`].
pub const NOT_SINK: u32 = u32::MAX;

thread_local! {
    /// Each thread's build scratch, kept between draws.
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// The working arrays of one build (none of them is part of the result).
#[derive(Default)]
struct Scratch {
    families: families::Scratch,
    assemble: assemble::Scratch,
}

impl Lattice {
    /// Builds point set `index` of the scenario's lattice (regular lattices
    /// ignore `index`: they are the same for every realization).
    pub fn build(sc: &Scenario, index: u64) -> Lattice {
        SCRATCH.with(|s| match s.try_borrow_mut() {
            Ok(mut s) => Self::build_with(sc, index, &mut s),
            // Only a build nested inside a build (none today) lands here.
            Err(_) => Self::build_with(sc, index, &mut Scratch::default()),
        })
    }

    fn build_with(sc: &Scenario, index: u64, s: &mut Scratch) -> Lattice {
        let points = families::points(sc, index, &mut s.families);
        assemble::assemble(sc, points, &mut s.families, &mut s.assemble)
    }

    /// The same graph with the noise-free costs of `sc`, which must share
    /// this lattice's geometry — cell, lattice kind, spacing, seed and draw
    /// ([`Lattice::geometry_key`]): the costs are the only part of a lattice
    /// that the materials, the layout and the pressure decide. Equal bit for
    /// bit to `Lattice::build(sc, index)`.
    pub fn recost(&mut self, sc: &Scenario) {
        let mut geometry = assemble::Geometry::default();
        assemble::costs(
            sc,
            &self.pos,
            &self.bonds,
            &mut geometry,
            &mut self.base_cost,
        );
    }

    /// What decides the geometry of a scenario's draws (everything of a
    /// lattice but its costs): the cell (size, split, exit, mirror,
    /// axisymmetry), the lattice kind and spacing, and for the isotropic
    /// family the seed. Two scenarios with equal keys have the same
    /// positions, bonds, CSR and sinks in draw k, for every k.
    pub fn geometry_key(sc: &Scenario) -> String {
        let seed = if Self::is_fixed(sc.lattice.kind) {
            None
        } else {
            Some(sc.ensemble.seed)
        };
        format!(
            "{:?}|{:?}|{:x}|{seed:?}",
            sc.cell,
            sc.lattice.kind,
            sc.lattice.spacing_cm.to_bits()
        )
    }

    /// Number of nodes.
    pub fn nodes(&self) -> usize {
        self.pos.len()
    }

    /// Neighbours of node `v`.
    #[inline]
    pub fn neighbours(&self, v: u32) -> &[Adj] {
        let (s, e) = (
            self.offsets[v as usize] as usize,
            self.offsets[v as usize + 1] as usize,
        );
        &self.adj[s..e]
    }

    /// True when the lattice is the same for every realization.
    pub(crate) fn is_fixed(kind: LatticeKind) -> bool {
        kind != LatticeKind::Isotropic
    }

    /// Assembles a lattice from explicit parts: positions, bonds (lower endpoint
    /// first), noise-free costs, source and sinks in tie-break order. Builds
    /// the CSR adjacency with each row sorted by neighbour index, so that the
    /// predecessor rule's "first entry" is a property of the graph, not of the
    /// construction order.
    pub fn from_graph(
        kind: LatticeKind,
        spacing: f64,
        pos: Vec<[f64; 2]>,
        bonds: Vec<[u32; 2]>,
        base_cost: Vec<f32>,
        source: u32,
        sinks: Vec<u32>,
    ) -> Lattice {
        let (offsets, adj) = assemble::csr(pos.len(), &bonds);
        let sink_rank = assemble::sink_ranks(pos.len(), &sinks);
        Lattice {
            kind,
            spacing,
            pos,
            bonds,
            base_cost,
            offsets,
            adj,
            source,
            sinks,
            sink_rank,
            mirrored: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice(kind: &str, extra: &[&str]) -> Lattice {
        let mut o = vec![format!("lattice.kind={kind}")];
        o.extend(extra.iter().map(|s| s.to_string()));
        let sc = Scenario::preset("refraction", &o).unwrap();
        Lattice::build(&sc, 0)
    }

    #[test]
    fn every_lattice_obeys_the_conventions() {
        for kind in LatticeKind::ALL {
            let l = lattice(kind.name(), &[]);
            let h = 4.5;
            assert_eq!(l.pos[l.source as usize], [0.0, 0.0], "{kind:?}");
            assert!(l.sinks.iter().all(|&s| l.pos[s as usize][1] == h));
            assert!(
                l.sinks
                    .windows(2)
                    .all(|p| l.pos[p[0] as usize][0] < l.pos[p[1] as usize][0])
            );
            for (b, &[u, v]) in l.bonds.iter().enumerate() {
                let (pu, pv) = (l.pos[u as usize], l.pos[v as usize]);
                assert!(pu[1] <= pv[1]);
                assert!(!(pu[1] == h && pv[1] == h), "top-top bond");
                assert!(pu[1] > 0.0 || u == l.source, "bottom node keeps a bond");
                assert!(l.base_cost[b] > 0.0);
            }
            for v in 0..l.nodes() as u32 {
                assert!(l.neighbours(v).windows(2).all(|p| p[0].node < p[1].node));
            }
        }
    }

    #[test]
    fn neighbour_counts_match_the_stencils() {
        for (kind, deg) in [
            ("square8", 8),
            ("square16", 16),
            ("square32", 32),
            ("triangular12", 12),
        ] {
            let l = lattice(kind, &[]);
            // An interior node far from the boundary has the full stencil.
            let c = l
                .pos
                .iter()
                .position(|p| (p[0] - 0.0).abs() < 1e-9 && (p[1] - 2.25).abs() < 0.05)
                .unwrap() as u32;
            assert_eq!(l.neighbours(c).len(), deg, "{kind}");
        }
    }

    #[test]
    fn isotropic_lattice_has_paper_scale_size_and_is_reproducible() {
        let l = lattice("isotropic", &[]);
        assert!((7000..8200).contains(&l.nodes()), "{}", l.nodes());
        let per_node = l.bonds.len() as f64 / l.nodes() as f64;
        assert!((8.0..10.5).contains(&per_node), "{per_node}");
        let again = lattice("isotropic", &[]);
        assert_eq!(l.pos, again.pos);
        assert_eq!(l.bonds, again.bonds);
        let sc = Scenario::preset("refraction", &[]).unwrap();
        let other = Lattice::build(&sc, 1);
        assert_ne!(l.pos, other.pos, "point sets differ between draws");
    }

    #[test]
    fn recosting_a_shared_geometry_equals_a_fresh_build() {
        let base = Scenario::preset("refraction", &[]).unwrap();
        for o in [
            "layout.regions.0.phi_deg=40.0",
            "pressure.law=\"uniform\"",
            "materials.glass.repose_deg=25.0",
        ] {
            let sc = Scenario::preset("refraction", &[o.to_string()]).unwrap();
            assert_eq!(
                Lattice::geometry_key(&sc),
                Lattice::geometry_key(&base),
                "{o}"
            );
            let mut shared = Lattice::build(&base, 3);
            shared.recost(&sc);
            let fresh = Lattice::build(&sc, 3);
            assert_eq!(shared.pos, fresh.pos);
            assert_eq!(shared.bonds, fresh.bonds);
            let bits = |l: &Lattice| l.base_cost.iter().map(|c| c.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&shared), bits(&fresh), "{o}");
            assert_ne!(
                bits(&shared),
                bits(&Lattice::build(&base, 3)),
                "{o} changes costs"
            );
        }
        for o in [
            "cell.width_cm=5.0",
            "ensemble.seed=2",
            "lattice.spacing_cm=0.06",
        ] {
            let sc = Scenario::preset("refraction", &[o.to_string()]).unwrap();
            assert_ne!(
                Lattice::geometry_key(&sc),
                Lattice::geometry_key(&base),
                "{o}"
            );
        }
    }

    #[test]
    fn base_cost_is_friction_times_pressure_times_length() {
        let l = lattice("square8", &["pressure.law=\"uniform\""]);
        let sc = Scenario::preset("refraction", &["pressure.law=\"uniform\"".into()]).unwrap();
        for (b, &[u, v]) in l.bonds.iter().enumerate().step_by(97) {
            let (pu, pv) = (l.pos[u as usize], l.pos[v as usize]);
            let len = (pv[0] - pu[0]).hypot(pv[1] - pu[1]);
            let mu = sc.friction_at(0.5 * (pu[0] + pv[0]), 0.5 * (pu[1] + pv[1]));
            assert_eq!(l.base_cost[b], (mu * len) as f32);
        }
    }
}

/// The lattices' bits, frozen: hashes of every array a solver, the kernel or
/// the rasterizer reads, for draws 0–7 of every preset with every lattice
/// kind (and the mirrored and fixed-exit variants). Any change of a builder
/// that moves one bit of one draw fails here, so that every documented
/// number and every stored result stays reproducible across versions; a
/// deliberate change is a crate version bump with these tables regenerated
/// (`SHEARZONE_PRINT_LATTICE_HASHES=1 cargo test --lib frozen -- --nocapture`).
#[cfg(test)]
mod frozen {
    use super::*;
    use crate::engine::raster::{Crossings, Grid};

    /// FNV-1a, 64 bit, over little-endian bytes: stable across platforms
    /// and Rust versions (std's hashers promise neither).
    #[derive(Clone, Copy)]
    struct Fnv(u64);

    impl Fnv {
        fn new() -> Self {
            Fnv(0xcbf2_9ce4_8422_2325)
        }
        fn bytes(&mut self, b: &[u8]) {
            for &x in b {
                self.0 = (self.0 ^ u64::from(x)).wrapping_mul(0x0100_0000_01b3);
            }
        }
        /// The little-endian bytes of each item, then their number.
        fn items<const N: usize>(&mut self, v: impl IntoIterator<Item = [u8; N]>) {
            let mut n = 0u64;
            for x in v {
                self.bytes(&x);
                n += 1;
            }
            self.bytes(&n.to_le_bytes());
        }
        fn u32s(&mut self, v: impl IntoIterator<Item = u32>) {
            self.items(v.into_iter().map(u32::to_le_bytes));
        }
        fn u64s(&mut self, v: impl IntoIterator<Item = u64>) {
            self.items(v.into_iter().map(u64::to_le_bytes));
        }
    }

    const FIELDS: [&str; 8] = [
        "pos",
        "bonds",
        "base_cost",
        "offsets",
        "adj",
        "sinks",
        "sink_rank",
        "crossings",
    ];

    /// Per field, one hash over draws 0–7.
    fn hashes(sc: &Scenario) -> [u64; 8] {
        let grid = Grid::new(sc);
        let mut h = [Fnv::new(); 8];
        for index in 0..8 {
            let l = Lattice::build(sc, index);
            let c = Crossings::new(&l, &grid);
            h[0].u64s(l.pos.iter().flat_map(|p| p.map(f64::to_bits)));
            h[1].u32s(l.bonds.iter().flatten().copied());
            h[2].u32s(l.base_cost.iter().map(|c| c.to_bits()));
            h[3].u32s(l.offsets.iter().copied());
            h[4].u32s(l.adj.iter().flat_map(|a| [a.node, a.bond]));
            h[5].u32s(
                l.sinks
                    .iter()
                    .copied()
                    .chain([l.source, u32::from(l.mirrored)]),
            );
            h[6].u32s(l.sink_rank.iter().copied());
            h[7].u32s(c.offsets.iter().copied());
            h[7].u32s(c.cells.iter().copied());
            h[7].u32s(c.closure_start.iter().copied().chain([c.ny, c.nz]));
        }
        h.map(|f| f.0)
    }

    /// The cases: every preset with every lattice kind, plus the variants
    /// whose branches no preset takes.
    fn cases() -> Vec<(String, Vec<String>)> {
        let mut v = Vec::new();
        for (preset, _, _) in crate::scenario::PRESETS {
            for kind in LatticeKind::ALL {
                v.push((
                    preset.to_string(),
                    vec![format!("lattice.kind=\"{}\"", kind.name())],
                ));
            }
        }
        for kind in ["isotropic", "square8", "triangular12"] {
            v.push((
                "refraction".into(),
                vec![
                    format!("lattice.kind=\"{kind}\""),
                    "cell.mirror=true".into(),
                ],
            ));
            v.push((
                "refraction".into(),
                vec![
                    format!("lattice.kind=\"{kind}\""),
                    "cell.exit_cm=-0.7".into(),
                ],
            ));
        }
        // Densities that differ: the overburden integral of the pressure.
        v.push((
            "deflection".into(),
            vec!["materials.corundum.density=1.6".into()],
        ));
        v.push(("lens".into(), vec!["cell.mirror=true".into()]));
        v
    }

    #[rustfmt::skip]
    const FROZEN: &[[u64; 8]] = &[
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x63078b18b4e58a65, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xb76dbae4315597e5, 0x3d7b746275f3cda5, 0x1a2576906eb15688], // refraction lattice.kind="isotropic"
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x5692fc3034694ac5, 0x348ab71987f949b5, 0x750c9207900f0025, 0x0264442fec4e6a35, 0xc02d0fe95a7e8175, 0x7e3fa96180954ac5], // refraction lattice.kind="triangular12"
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0x769f17349ae951f5, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xc1d2845af7abd0f5], // refraction lattice.kind="square8"
        [0xae65b3229852c695, 0xa07d58a5cbb7b215, 0x92ef720b026ad1c5, 0x907e1fcaf8b8da35, 0x5422092c76c53d35, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0x78de213654879365], // refraction lattice.kind="square16"
        [0xae65b3229852c695, 0x6d48716a5008d9b5, 0xc88f321cd12f36c5, 0x066a1dfc7e7b94a5, 0x978d8e0c87f61cf5, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xd5ba5ed4a5ae44b5], // refraction lattice.kind="square32"
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x301ed789cf1a0810, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xb76dbae4315597e5, 0x3d7b746275f3cda5, 0x1a2576906eb15688], // deflection lattice.kind="isotropic"
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x840c7440a096c865, 0x348ab71987f949b5, 0x750c9207900f0025, 0x0264442fec4e6a35, 0xc02d0fe95a7e8175, 0x7e3fa96180954ac5], // deflection lattice.kind="triangular12"
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0xc958946393bcd2a5, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xc1d2845af7abd0f5], // deflection lattice.kind="square8"
        [0xae65b3229852c695, 0xa07d58a5cbb7b215, 0x79c4af1af0069b35, 0x907e1fcaf8b8da35, 0x5422092c76c53d35, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0x78de213654879365], // deflection lattice.kind="square16"
        [0xae65b3229852c695, 0x6d48716a5008d9b5, 0x9d6e0cc46be9dd85, 0x066a1dfc7e7b94a5, 0x978d8e0c87f61cf5, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xd5ba5ed4a5ae44b5], // deflection lattice.kind="square32"
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x5e73ce897e78cc3e, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xb76dbae4315597e5, 0x3d7b746275f3cda5, 0x1a2576906eb15688], // homogeneous lattice.kind="isotropic"
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x4537ef9ea889c085, 0x348ab71987f949b5, 0x750c9207900f0025, 0x0264442fec4e6a35, 0xc02d0fe95a7e8175, 0x7e3fa96180954ac5], // homogeneous lattice.kind="triangular12"
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0xd8495baa50444745, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xc1d2845af7abd0f5], // homogeneous lattice.kind="square8"
        [0xae65b3229852c695, 0xa07d58a5cbb7b215, 0x06f2ec2930a53195, 0x907e1fcaf8b8da35, 0x5422092c76c53d35, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0x78de213654879365], // homogeneous lattice.kind="square16"
        [0xae65b3229852c695, 0x6d48716a5008d9b5, 0x633a2bc0dc169145, 0x066a1dfc7e7b94a5, 0x978d8e0c87f61cf5, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xd5ba5ed4a5ae44b5], // homogeneous lattice.kind="square32"
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0xd2be13a8e8522d91, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0x954ee5a7ea90bae5, 0xa64e693bb4baeea5, 0x9c70c785ecc27630], // fermat lattice.kind="isotropic"
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x4686361546c44dc5, 0x348ab71987f949b5, 0x750c9207900f0025, 0xa6226d7b14ece8f5, 0x6add34617b574ed5, 0xa6a2eb3f9efafc65], // fermat lattice.kind="triangular12"
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0x2b8fb60db8d8fb25, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0x100f548a4ce3c815, 0xfd39d1a9f582a715, 0xdb73fdaf175ab455], // fermat lattice.kind="square8"
        [0xae65b3229852c695, 0xa07d58a5cbb7b215, 0x8c5369bb78f58a95, 0x907e1fcaf8b8da35, 0x5422092c76c53d35, 0x100f548a4ce3c815, 0xfd39d1a9f582a715, 0x08f26b8a6cdc00e5], // fermat lattice.kind="square16"
        [0xae65b3229852c695, 0x6d48716a5008d9b5, 0x774dc4d212a5fe55, 0x066a1dfc7e7b94a5, 0x978d8e0c87f61cf5, 0x100f548a4ce3c815, 0xfd39d1a9f582a715, 0x6710c49910e29d35], // fermat lattice.kind="square32"
        [0xea019386aed3fbbf, 0xe56bb2c5028f0d6d, 0xa7d12c2ceb68352a, 0xfa4e0113af686317, 0x187f1716e0b4f47d, 0xd064a2c9fa5f3665, 0x82b9adf11b824405, 0xe66187965fa29fd0], // lens lattice.kind="isotropic"
        [0xe1f71819ae334ec5, 0xdd3662522eeb0d75, 0x2ffe8322fdbea3d5, 0x2f12c22f89e89dc5, 0xacbfcac77f375645, 0x355d5b505f93d925, 0x1fe7c077422e3415, 0x9de43a6ba9306585], // lens lattice.kind="triangular12"
        [0x454cbfc1eaae16d5, 0x33225f7fa2b58a95, 0xc274906029c33225, 0x9a3685af2e1307d5, 0xd4e9164fd2ea3445, 0xcddea2230ec543e5, 0x03a543a5aa1f8315, 0xf4e1cd171022aaa5], // lens lattice.kind="square8"
        [0x454cbfc1eaae16d5, 0x1ef44a9d59066925, 0x4cdc47180474bb65, 0x0da2adb847134b25, 0x43f0e6d4cb9dc125, 0xcddea2230ec543e5, 0x03a543a5aa1f8315, 0xb98b534616513db5], // lens lattice.kind="square16"
        [0x454cbfc1eaae16d5, 0xed380a0d51cfe4b5, 0xc24e6e884fbdb725, 0xb132fe5cd5ffa1e5, 0x03242bb446a07965, 0xcddea2230ec543e5, 0x03a543a5aa1f8315, 0xe3d17c6ad1c5f1e5], // lens lattice.kind="square32"
        [0x21e95ec05f9067a4, 0xa3838fc522c55913, 0x8fff1e70f0810ade, 0x9dbfaf2e39b9bce4, 0xc30299286dc99198, 0x476c677f83234a55, 0x7eea9b34a143b495, 0x1abcd797fd662ac8], // couette lattice.kind="isotropic"
        [0x0bdb643b83494aa5, 0x3ca1f64981287a55, 0x8bee85b07f013ea5, 0x273ef1e3bef565f5, 0x5a05f983c2ec4a55, 0xeb6045c45bc66bc5, 0xdda169b0e6a55325, 0x4c9e3fb0e1bde055], // couette lattice.kind="triangular12"
        [0x21a5120cd7698125, 0xf1770b931b8d7b75, 0x86002ca3ca82f745, 0xfe98ac54488c6855, 0xb9e7c43d2b986f65, 0xd6ebf43cb9f45d25, 0x1f11dbe965a0b2b5, 0x0ccd43617a59a335], // couette lattice.kind="square8"
        [0x21a5120cd7698125, 0x0fafc6e2d3d39f45, 0x7f878463f401d0d5, 0x9a4e0508b2198435, 0xdd91dcd9d1f752e5, 0xd6ebf43cb9f45d25, 0x1f11dbe965a0b2b5, 0x0a0ee6ac157b6855], // couette lattice.kind="square16"
        [0x21a5120cd7698125, 0xa0302b46ec150a15, 0xf5db52829d64f3c5, 0x8a65676123058385, 0xc3b21777d407dd55, 0xd6ebf43cb9f45d25, 0x1f11dbe965a0b2b5, 0x0e785362b5f99475], // couette lattice.kind="square32"
        [0x2e229e42b92dc79e, 0xe17083a21c5c4935, 0x63078b18b4e58a65, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xd0f32ded65230ca5, 0x3d7b746275f3cda5, 0x18bebd3f5e2cd17b], // refraction lattice.kind="isotropic" cell.mirror=true
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x63078b18b4e58a65, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0x9d48bf0342e82e65, 0x7909133b363846a5, 0x9c70c785ecc27630], // refraction lattice.kind="isotropic" cell.exit_cm=-0.7
        [0xbb6c94ba84e26995, 0xe2c7f021e4371985, 0x769f17349ae951f5, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0x2948bead07ae1f65, 0x57bd77f307f0f0b5, 0x14ccb51f0e033125], // refraction lattice.kind="square8" cell.mirror=true
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0x769f17349ae951f5, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0xa16195a76a86c8a5, 0x0e98090467f22d15, 0xdb73fdaf175ab455], // refraction lattice.kind="square8" cell.exit_cm=-0.7
        [0x38462350119c21c5, 0x8cf728d4faeeffc5, 0x5692fc3034694ac5, 0x348ab71987f949b5, 0x750c9207900f0025, 0xfd4cd26d03d1b925, 0xc02d0fe95a7e8175, 0x45cbfa829add9325], // refraction lattice.kind="triangular12" cell.mirror=true
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x5692fc3034694ac5, 0x348ab71987f949b5, 0x750c9207900f0025, 0x4d7e8d78371070f5, 0x56633a5eeff95cd5, 0xa6a2eb3f9efafc65], // refraction lattice.kind="triangular12" cell.exit_cm=-0.7
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x3ae45a475cef9000, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xb76dbae4315597e5, 0x3d7b746275f3cda5, 0x1a2576906eb15688], // deflection materials.corundum.density=1.6
        [0xb0e3868f47eb11bf, 0xe56bb2c5028f0d6d, 0xa7d12c2ceb68352a, 0xfa4e0113af686317, 0x187f1716e0b4f47d, 0x587f5c4e793489a5, 0x82b9adf11b824405, 0x7236bc49af2c0a2b], // lens cell.mirror=true
    ];

    #[test]
    fn every_lattice_keeps_its_bits() {
        let print = std::env::var_os("SHEARZONE_PRINT_LATTICE_HASHES").is_some();
        let cases = cases();
        let mut bad = Vec::new();
        for (i, (preset, o)) in cases.iter().enumerate() {
            let sc = Scenario::preset(preset, o).expect("valid case");
            let h = hashes(&sc);
            if print {
                let hex: Vec<String> = h.iter().map(|x| format!("0x{x:016x}")).collect();
                println!("        [{}], // {preset} {}", hex.join(", "), o.join(" "));
                continue;
            }
            let want = FROZEN
                .get(i)
                .unwrap_or_else(|| panic!("no frozen hashes for case {i}"));
            for (f, name) in FIELDS.iter().enumerate() {
                if h[f] != want[f] {
                    bad.push(format!("{preset} {}: {name}", o.join(" ")));
                }
            }
        }
        if print {
            return;
        }
        assert_eq!(FROZEN.len(), cases.len(), "one frozen row per case");
        assert!(bad.is_empty(), "lattice bits changed:\n{}", bad.join("\n"));
    }
}
