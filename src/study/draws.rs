//! One draw, many points: the lattice draws of points that share their
//! geometry are built once.
//!
//! Input: the points' scenarios, in the order they run. Output: draw k of
//! each point — the same lattice and crossing table as a build of its own
//! ([`super::prepare`]), but built only by the first point that asks for
//! it; later points get a copy with their own costs ([`Lattice::recost`]).
//! Points share draw k when their [`Lattice::geometry_key`] and their
//! evaluation grid are equal (a Δ or friction sweep, a `--fixed-geometry`
//! φ sweep, the Δ values of `calibrate`, the panels of Fig. 5).
//!
//! The cache knows from the start how many points will ask for each draw,
//! so an entry is dropped as soon as its last point took it, and it holds
//! at most `budget` bytes: a draw that does not fit is not kept, and the
//! points after it build it again (the result is the same). Points still
//! finish in order; the cache only decides who builds. A draw that one
//! builder is making is waited for, not built twice.

use std::collections::HashMap;
use std::sync::{Arc, Condvar, Mutex};

use super::{Prepared, prepare};
use crate::engine::lattice::Lattice;
use crate::engine::raster::Grid;
use crate::scenario::Scenario;

/// Draws shared between points (see the module docs).
pub struct DrawCache {
    state: Mutex<State>,
    built: Condvar,
    budget: u64,
}

#[derive(Default)]
struct State {
    /// Per geometry, the number of draws each point uses (sorted).
    draws: HashMap<String, Vec<u64>>,
    /// Draws kept or being built, by (geometry, draw index).
    entries: HashMap<(String, u64), Entry>,
    /// Bytes of the kept draws.
    bytes: u64,
}

enum Entry {
    /// A builder is making it; wait on `built`.
    Building,
    /// Kept for `left` more points.
    Ready { draw: Arc<Prepared>, left: u64 },
}

/// The cache's name for a scenario's draws.
fn key(sc: &Scenario, grid: &Grid) -> String {
    format!("{}|{grid:?}", Lattice::geometry_key(sc))
}

impl DrawCache {
    /// A cache for the points `scs` (in run order), holding at most
    /// `budget` bytes of draws.
    pub fn new(scs: &[Scenario], budget: u64) -> DrawCache {
        let mut draws: HashMap<String, Vec<u64>> = HashMap::new();
        for sc in scs {
            let n = sc.ensemble.realizations.div_ceil(super::per_lattice(sc));
            draws.entry(key(sc, &Grid::new(sc))).or_default().push(n);
        }
        for v in draws.values_mut() {
            v.sort_unstable();
        }
        DrawCache {
            state: Mutex::new(State {
                draws,
                ..State::default()
            }),
            built: Condvar::new(),
            budget,
        }
    }

    /// Draw `index` of `sc` on `grid`, and whether this call built it (a
    /// miss) rather than copying it from an earlier point's build.
    pub fn get(&self, sc: &Scenario, grid: &Grid, index: u64) -> (Prepared, bool) {
        let id = (key(sc, grid), index);
        let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            match st.entries.get_mut(&id) {
                Some(Entry::Ready { draw, left }) => {
                    let draw = draw.clone();
                    *left -= 1;
                    if *left == 0 {
                        st.bytes -= draw.heap_bytes();
                        st.entries.remove(&id);
                    }
                    drop(st);
                    // Copied outside the lock; the last user takes the
                    // kept copy itself.
                    let mut p = Arc::try_unwrap(draw).unwrap_or_else(|d| (*d).clone());
                    p.lattice.recost(sc);
                    return (p, false);
                }
                Some(Entry::Building) => {
                    st = self.built.wait(st).unwrap_or_else(|e| e.into_inner());
                }
                None => break,
            }
        }
        // Points that will ask for this draw after this one.
        let users = st
            .draws
            .get(&id.0)
            .map_or(0, |v| v.iter().filter(|&&n| n > index).count() as u64);
        if users <= 1 {
            drop(st);
            return (prepare(sc, grid, index), true);
        }
        st.entries.insert(id.clone(), Entry::Building);
        drop(st);
        let built =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| prepare(sc, grid, index)));
        let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
        st.entries.remove(&id);
        if let Ok(p) = &built {
            let bytes = p.heap_bytes();
            if st.bytes + bytes <= self.budget {
                st.bytes += bytes;
                let draw = Arc::new(p.clone());
                st.entries.insert(
                    id,
                    Entry::Ready {
                        draw,
                        left: users - 1,
                    },
                );
            }
        }
        drop(st);
        self.built.notify_all();
        match built {
            Ok(p) => (p, true),
            Err(panic) => std::panic::resume_unwind(panic),
        }
    }

    /// Bytes of the draws kept now.
    #[cfg(test)]
    fn bytes(&self) -> u64 {
        self.state.lock().map(|s| s.bytes).unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(o: &[&str]) -> Scenario {
        let mut v: Vec<String> = vec![
            "cell.width_cm=1.2".into(),
            "cell.height_cm=1.0".into(),
            "lattice.redraw_every=4".into(),
            "ensemble.realizations=12".into(),
            "ensemble.batches=2".into(),
        ];
        v.extend(o.iter().map(|s| s.to_string()));
        Scenario::preset("refraction", &v).unwrap()
    }

    #[test]
    fn points_of_one_geometry_share_draws_with_their_own_costs() {
        let scs = [
            point(&["layout.regions.0.phi_deg=50.0"]),
            point(&["layout.regions.0.phi_deg=60.0", "pressure.law=\"uniform\""]),
            point(&["layout.regions.0.phi_deg=70.0"]),
            point(&["ensemble.seed=9"]),
        ];
        let cache = DrawCache::new(&scs, u64::MAX);
        let mut built = 0;
        for sc in &scs {
            let grid = Grid::new(sc);
            for k in 0..3 {
                let (p, b) = cache.get(sc, &grid, k);
                built += u32::from(b);
                let own = prepare(sc, &grid, k);
                assert_eq!(p.lattice.pos, own.lattice.pos);
                assert_eq!(p.lattice.bonds, own.lattice.bonds);
                assert_eq!(p.lattice.adj, own.lattice.adj);
                assert_eq!(p.crossings, own.crossings);
                let bits =
                    |l: &Lattice| l.base_cost.iter().map(|c| c.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&p.lattice), bits(&own.lattice));
            }
        }
        // Three points share draws 0–2, the fourth has its own seed.
        assert_eq!(built, 3 + 3);
        assert_eq!(
            cache.bytes(),
            0,
            "every shared draw was dropped after its last point"
        );
    }

    #[test]
    fn a_draw_that_does_not_fit_is_built_again() {
        let scs = [point(&[]), point(&["layout.regions.0.phi_deg=60.0"])];
        let cache = DrawCache::new(&scs, 1);
        let grid = Grid::new(&scs[0]);
        assert!(cache.get(&scs[0], &grid, 0).1);
        assert!(cache.get(&scs[1], &grid, 0).1);
        assert_eq!(cache.bytes(), 0);
    }
}
