//! Budget: how much memory this machine lets a run use, and the run's
//! pre-flight check of a scenario against it. Kept out of scenario
//! validation on purpose: whether a scenario is valid must not depend on the
//! machine that reads it.
//!
//! The limit is the smaller of the physical memory (`MemTotal` in
//! /proc/meminfo) and the cgroup v2 `memory.max` of this process (containers
//! and Slurm jobs set it). `RLIMIT_AS` is deliberately not used: Vulkan
//! drivers reserve large virtual ranges that are never resident.

use crate::error::{Error, Result};
use crate::scenario::Scenario;

/// Fraction of the limit one run may plan to use.
const SHARE: f64 = 0.5;

/// The memory this process may use, in bytes, when it can be read.
pub fn memory_limit_bytes() -> Option<u64> {
    let total = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| meminfo_total_bytes(&s));
    let cgroup = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|c| cgroup_v2_path(&c))
        .and_then(|p| std::fs::read_to_string(format!("/sys/fs/cgroup{p}/memory.max")).ok())
        .and_then(|m| parse_memory_max(&m));
    match (total, cgroup) {
        (Some(t), Some(c)) => Some(t.min(c)),
        (t, c) => t.or(c),
    }
}

/// `MemTotal` of /proc/meminfo, in bytes.
fn meminfo_total_bytes(meminfo: &str) -> Option<u64> {
    meminfo
        .lines()
        .find(|l| l.starts_with("MemTotal:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse::<u64>().ok())
        .map(|kib| kib * 1024)
}

/// The cgroup v2 path of this process (the `0::` line of /proc/self/cgroup).
fn cgroup_v2_path(cgroup: &str) -> Option<String> {
    cgroup
        .lines()
        .find_map(|l| l.strip_prefix("0::"))
        .map(|p| p.trim().to_owned())
}

/// A cgroup `memory.max`: a byte count, or `max` for no limit.
fn parse_memory_max(text: &str) -> Option<u64> {
    text.trim().parse().ok()
}

/// Pre-flight: refuses a scenario whose memory estimate exceeds half of
/// `limit` bytes, naming the lattice spacing (the knob that sets it).
pub(crate) fn check_against(sc: &Scenario, limit: u64) -> Result<()> {
    let need = sc.memory_estimate_bytes();
    let budget = limit as f64 * SHARE;
    if need > budget {
        return Err(Error::scenario(
            "lattice.spacing_cm",
            sc.lattice.spacing_cm,
            format!(
                "a spacing that fits in memory: this run needs about {:.1} GiB, the budget is \
                 {:.1} GiB (half of the {:.1} GiB this process may use)",
                need / 2f64.powi(30),
                budget / 2f64.powi(30),
                limit as f64 / 2f64.powi(30)
            ),
        ));
    }
    Ok(())
}

/// Pre-flight against this machine's limit (16 GiB when it cannot be read).
pub fn check(sc: &Scenario) -> Result<()> {
    check_against(sc, memory_limit_bytes().unwrap_or(16 << 30))
}

/// Lattice draws a run may hold ahead (built or being built, besides the
/// ones being solved): what fits in the budget left after the scenario's
/// estimate (which counts two lattices), at least `floor`, at most `cap`.
/// `limit` and the estimate in bytes, `lattice_bytes` one draw's.
pub fn lattices_ahead(
    limit: u64,
    estimate: f64,
    lattice_bytes: u64,
    floor: usize,
    cap: usize,
) -> usize {
    let left = (limit as f64 * SHARE - estimate).max(0.0);
    let fit = (left / lattice_bytes.max(1) as f64) as usize + 1;
    fit.clamp(floor.max(1), cap.max(floor.max(1)))
}

/// [`lattices_ahead`] against this machine's limit (16 GiB when it cannot be
/// read).
pub fn lattices_ahead_here(sc: &Scenario, lattice_bytes: u64, floor: usize, cap: usize) -> usize {
    lattices_ahead(
        memory_limit_bytes().unwrap_or(16 << 30),
        sc.memory_estimate_bytes(),
        lattice_bytes,
        floor,
        cap,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattices_ahead_fill_what_the_budget_leaves() {
        // 1 GiB limit: half is the budget, 100 MiB of it estimated; 10 MiB per draw.
        let (limit, est, one) = (1u64 << 30, 100.0 * 1048576.0, 10u64 << 20);
        assert_eq!(lattices_ahead(limit, est, one, 2, 1000), 41 + 1);
        assert_eq!(lattices_ahead(limit, est, one, 2, 16), 16);
        // Nothing left: the floor (the estimate already counts two).
        assert_eq!(lattices_ahead(limit, 1e12, one, 2, 16), 2);
        assert_eq!(lattices_ahead(limit, est, 0, 0, 8), 8);
    }

    #[test]
    fn parses_meminfo_and_cgroup_files() {
        let mi = "MemTotal:       24596828 kB\nMemFree:  1 kB\n";
        assert_eq!(meminfo_total_bytes(mi), Some(24596828 * 1024));
        assert_eq!(
            cgroup_v2_path("0::/user.slice/job_7\n").as_deref(),
            Some("/user.slice/job_7")
        );
        assert_eq!(cgroup_v2_path("1:cpu:/x\n"), None);
        assert_eq!(parse_memory_max("max\n"), None);
        assert_eq!(parse_memory_max("4294967296\n"), Some(4 << 30));
    }

    #[test]
    fn a_fine_lattice_is_refused_by_a_small_limit_only() {
        let sc = Scenario::preset("refraction", &["lattice.spacing_cm=0.01".into()]).unwrap();
        let need = sc.memory_estimate_bytes();
        assert!(check_against(&sc, (need * 4.0) as u64).is_ok());
        let e = check_against(&sc, (need * 1.5) as u64).unwrap_err();
        assert!(e.to_string().contains("lattice.spacing_cm"), "{e}");
        assert!(e.is_input_error());
    }
}
