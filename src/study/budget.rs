//! Budget: how much memory this machine lets a run use, and the run's
//! pre-flight check of a scenario against it. Kept out of scenario
//! validation on purpose: whether a scenario is valid must not depend on the
//! machine that reads it.
//!
//! The limit is the smallest of the physical memory (`MemTotal` in
//! /proc/meminfo) and every cgroup limit on the way from this process's
//! cgroup up to the root: cgroup v2 `memory.max` at each level, cgroup v1
//! `memory.limit_in_bytes` at each level and the leaf's
//! `hierarchical_memory_limit` (a Slurm job's limit often sits on a parent:
//! `job_N` above `step_M`). A run may plan to use half of it.
//!
//! The address-space limits (`RLIMIT_AS`, `RLIMIT_DATA`: `ulimit -v`, PBS
//! and SGE's `h_vmem`) limit virtual memory, which Vulkan drivers reserve
//! in large ranges that are never resident, so they get a model of their
//! own: the process's virtual size (data size) when the check runs — after
//! the backend was opened, its reservations included — plus the run's
//! estimate must fit under the soft limit.

use crate::error::{Error, Result};
use crate::scenario::Scenario;

/// Fraction of the limit one run may plan to use.
const SHARE: f64 = 0.5;

/// A memory limit and where it comes from.
#[derive(Clone, Debug, PartialEq)]
pub struct Limit {
    /// Bytes.
    pub bytes: u64,
    /// Where the number was read, e.g. `cgroup v1 memory.limit_in_bytes
    /// of /slurm/uid_0/job_7`.
    pub source: String,
}

/// Bytes a run of scenario `sc` needs at its peak, which is the final
/// write: two lattices (the one being solved and the next, built ahead)
/// with solver scratch and crossing tables; the per-batch accumulators
/// (`acc`) six times over — the integers, their total and prefix sums,
/// the checkpoint state and `ensemble.bin`, the per-batch array of
/// `result.nc` and its image; per grid cell 128 bytes of the fields
/// (displacement, strain and their NetCDF copies); the stored exits three
/// times; and 48 MiB for the program itsc. The factors are fitted to
/// the peak resident size measured on the `refraction` preset with
/// 0.76 M and 2.1 M cells, 10 and 20 batches (the fit: 5 × acc,
/// 111 B per cell, 25 MiB; the estimate keeps a margin above it, and a
/// test holds it between the peak and twice the peak). Lattice draws
/// held ahead beyond two are not counted: they fill what the budget
/// leaves ([`lattices_ahead`]). An estimate for the run's
/// pre-flight, independent of the machine.
pub fn memory_estimate_bytes(sc: &Scenario) -> f64 {
    let (w, h, a) = (sc.cell.width_cm, sc.cell.height_cm, sc.lattice.spacing_cm);
    let (ny, nz) = sc.grid_shape();
    let acc = f64::from(sc.ensemble.batches) * (ny * nz) as f64 * 8.0;
    let exits = sc
        .ensemble
        .realizations
        .min(crate::engine::ensemble::MAX_STORED_EXITS) as f64
        * 4.0;
    let cells = (ny * nz) as f64;
    2.0 * crate::scenario::lattice_bytes(crate::scenario::estimated_nodes(w, h, a), sc.lattice.kind)
        + 6.0 * acc
        + 128.0 * cells
        + 3.0 * exits
        + 48.0 * 1048576.0
}

/// The memory this process may use, in bytes, when it can be read.
pub fn memory_limit_bytes() -> Option<u64> {
    memory_limit().map(|l| l.bytes)
}

/// The smallest memory limit of this process (see the module docs).
pub fn memory_limit() -> Option<Limit> {
    let read = |p: &str| std::fs::read_to_string(p).ok();
    let mut limits: Vec<Limit> = Vec::new();
    if let Some(t) = read("/proc/meminfo").and_then(|s| meminfo_total_bytes(&s)) {
        limits.push(Limit {
            bytes: t,
            source: "the physical memory (MemTotal)".into(),
        });
    }
    if let (Some(cg), Some(mi)) = (read("/proc/self/cgroup"), read("/proc/self/mountinfo")) {
        limits.extend(cgroup_limits(&cg, &mi, &|p| {
            std::fs::read_to_string(p).ok()
        }));
    }
    limits.into_iter().min_by_key(|l| l.bytes)
}

/// Every cgroup memory limit on the way up from this process's cgroups
/// (`/proc/self/cgroup`), under the mounts of `/proc/self/mountinfo`;
/// `read` reads a file (a parameter, so that tests use a fake tree).
fn cgroup_limits(
    cgroup: &str,
    mountinfo: &str,
    read: &dyn Fn(&str) -> Option<String>,
) -> Vec<Limit> {
    let mut out = Vec::new();
    for (fstype, opts, root, mount) in cgroup_mounts(mountinfo) {
        let (v2, path) = if fstype == "cgroup2" {
            (true, cgroup.lines().find_map(|l| l.strip_prefix("0::")))
        } else if opts.split(',').any(|o| o == "memory") {
            let p = cgroup.lines().find_map(|l| {
                let mut f = l.splitn(3, ':');
                let (_, ctl, p) = (f.next()?, f.next()?, f.next()?);
                ctl.split(',').any(|c| c == "memory").then_some(p)
            });
            (false, p)
        } else {
            continue;
        };
        let Some(path) = path.map(str::trim) else {
            continue;
        };
        // The path is relative to the hierarchy's root; the mount shows
        // the part below `root` (a container sees its own cgroup as /).
        let below = path
            .strip_prefix(root.trim_end_matches('/'))
            .unwrap_or(path);
        let (version, file, parse): (_, _, fn(&str) -> Option<u64>) = if v2 {
            ("v2", "memory.max", parse_memory_max)
        } else {
            ("v1", "memory.limit_in_bytes", parse_v1_limit)
        };
        let mut dir = below.trim_end_matches('/').to_owned();
        loop {
            let at = format!("{mount}{dir}");
            if let Some(b) = read(&format!("{at}/{file}")).and_then(|t| parse(&t)) {
                let shown = if dir.is_empty() { "/" } else { dir.as_str() };
                out.push(Limit {
                    bytes: b,
                    source: format!("cgroup {version} {file} of {shown}"),
                });
            }
            match dir.rfind('/') {
                Some(i) => dir.truncate(i),
                None => break,
            }
        }
        // v1 also states the smallest limit above the leaf (listed after
        // the levels, so that a tie names the level that sets it).
        if !v2 {
            let leaf = below.trim_end_matches('/');
            let stat = read(&format!("{mount}{leaf}/memory.stat")).unwrap_or_default();
            if let Some(b) = stat
                .lines()
                .find_map(|l| l.strip_prefix("hierarchical_memory_limit "))
                .and_then(parse_v1_limit)
            {
                out.push(Limit {
                    bytes: b,
                    source: format!("cgroup v1 hierarchical_memory_limit of {leaf}"),
                });
            }
        }
    }
    out
}

/// The cgroup mounts of a mountinfo text: (fstype, super options, root
/// within the hierarchy, mount point).
fn cgroup_mounts(mountinfo: &str) -> Vec<(&str, &str, &str, &str)> {
    mountinfo
        .lines()
        .filter_map(|l| {
            let (pre, post) = l.split_once(" - ")?;
            let pre: Vec<&str> = pre.split_whitespace().collect();
            let mut post = post.split_whitespace();
            let (fstype, _src, opts) = (post.next()?, post.next()?, post.next()?);
            (fstype == "cgroup" || fstype == "cgroup2").then_some((
                fstype,
                opts,
                *pre.get(3)?,
                *pre.get(4)?,
            ))
        })
        .collect()
}

/// A cgroup v1 limit in bytes; the "unlimited" value (the largest page
/// multiple below 2⁶³) is no limit.
fn parse_v1_limit(text: &str) -> Option<u64> {
    text.trim()
        .parse::<u64>()
        .ok()
        .filter(|&b| b < (1u64 << 62))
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

/// A cgroup `memory.max`: a byte count, or `max` for no limit.
fn parse_memory_max(text: &str) -> Option<u64> {
    text.trim().parse().ok()
}

/// The soft limit of one row of /proc/self/limits (`Max address space`,
/// `Max data size`), in bytes; `None` when unlimited.
fn rlimit(limits: &str, row: &str) -> Option<u64> {
    limits
        .lines()
        .find_map(|l| l.strip_prefix(row))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// A `VmSize:`/`VmData:` line of /proc/self/status, in bytes.
fn status_bytes(status: &str, key: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|v| v.parse::<u64>().ok())
        .map(|kib| kib * 1024)
}

/// Pre-flight against the address-space limits: the virtual size (data
/// size) now plus `need` bytes must fit under `RLIMIT_AS` (`RLIMIT_DATA`).
/// `limits` and `status` are the texts of /proc/self/limits and
/// /proc/self/status.
fn check_address_space(sc: &Scenario, need: f64, limits: &str, status: &str) -> Result<()> {
    for (row, key, name) in [
        (
            "Max address space",
            "VmSize:",
            "RLIMIT_AS (ulimit -v, h_vmem)",
        ),
        ("Max data size", "VmData:", "RLIMIT_DATA (ulimit -d)"),
    ] {
        let (Some(limit), Some(now)) = (rlimit(limits, row), status_bytes(status, key)) else {
            continue;
        };
        if now as f64 + need > limit as f64 {
            return Err(Error::scenario(
                "lattice.spacing_cm",
                sc.lattice.spacing_cm,
                format!(
                    concat!(
                        "a spacing (or a coarser grid.cell_cm, fewer ensemble.batches) that fits in memory: ",
                        "this run needs about {:.2} GiB more, and ",
                        "{} of {:.2} GiB leaves {:.2} GiB beside the {:.2} GiB this process ",
                        "has mapped already (its GPU driver's reservations included)"
                    ),
                    need / 2f64.powi(30),
                    name,
                    limit as f64 / 2f64.powi(30),
                    (limit as f64 - now as f64).max(0.0) / 2f64.powi(30),
                    now as f64 / 2f64.powi(30)
                ),
            ));
        }
    }
    Ok(())
}

/// Pre-flight: refuses a scenario whose memory estimate exceeds half of
/// `limit`, naming the lattice spacing (the knob that sets it) and where
/// the limit comes from.
pub(crate) fn check_against(sc: &Scenario, limit: &Limit) -> Result<()> {
    let need = memory_estimate_bytes(sc);
    let budget = limit.bytes as f64 * SHARE;
    if need > budget {
        return Err(Error::scenario(
            "lattice.spacing_cm",
            sc.lattice.spacing_cm,
            format!(
                concat!(
                    "a spacing (or a coarser grid.cell_cm, fewer ensemble.batches) that fits in ",
                    "memory: this run needs about {:.2} GiB, the budget is {:.2} GiB (half of the ",
                    "{:.2} GiB this process may use: {})"
                ),
                need / 2f64.powi(30),
                budget / 2f64.powi(30),
                limit.bytes as f64 / 2f64.powi(30),
                limit.source
            ),
        ));
    }
    Ok(())
}

/// Pre-flight against this machine's limits (16 GiB when none can be
/// read): the smallest memory limit, then the address-space limits.
pub fn check(sc: &Scenario) -> Result<()> {
    let limit = memory_limit().unwrap_or(Limit {
        bytes: 16 << 30,
        source: "an assumed 16 GiB (no limit could be read)".into(),
    });
    check_against(sc, &limit)?;
    let read = |p: &str| std::fs::read_to_string(p).unwrap_or_default();
    check_address_space(
        sc,
        memory_estimate_bytes(sc),
        &read("/proc/self/limits"),
        &read("/proc/self/status"),
    )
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
        memory_estimate_bytes(sc),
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
        assert_eq!(parse_memory_max("max\n"), None);
        assert_eq!(parse_memory_max("4294967296\n"), Some(4 << 30));
    }

    #[test]
    fn a_fine_lattice_is_refused_by_a_small_limit_only() {
        let sc = Scenario::preset("refraction", &["lattice.spacing_cm=0.01".into()]).unwrap();
        let need = memory_estimate_bytes(&sc);
        let limit = |bytes: f64| Limit {
            bytes: bytes as u64,
            source: "cgroup v1 memory.limit_in_bytes of /slurm/job_7".into(),
        };
        assert!(check_against(&sc, &limit(need * 4.0)).is_ok());
        let e = check_against(&sc, &limit(need * 1.5)).unwrap_err();
        assert!(e.to_string().contains("lattice.spacing_cm"), "{e}");
        assert!(e.to_string().contains("/slurm/job_7"), "{e}");
        assert!(e.is_input_error());
    }

    /// A fake cgroup tree: v1 memory mounted at /sys/fs/cgroup/memory and v2
    /// at /sys/fs/cgroup/unified; the job's limit sits on the parent.
    #[test]
    fn every_cgroup_level_is_read_in_v1_and_v2() {
        let mountinfo = "\
32 23 0:29 / /sys/fs/cgroup rw,relatime - tmpfs tmpfs rw,mode=755
36 32 0:33 / /sys/fs/cgroup/memory rw,relatime - cgroup cgroup rw,memory
37 32 0:34 / /sys/fs/cgroup/cpu rw,relatime - cgroup cgroup rw,cpu
40 32 0:37 / /sys/fs/cgroup/unified rw,relatime - cgroup2 cgroup2 rw
";
        let cgroup = "4:memory:/slurm/job_7/step_0\n1:cpu:/slurm\n0::/user/job_7/step_0\n";
        let files: std::collections::HashMap<&str, &str> = [
            (
                "/sys/fs/cgroup/memory/slurm/job_7/step_0/memory.limit_in_bytes",
                "9223372036854771712\n",
            ),
            (
                "/sys/fs/cgroup/memory/slurm/job_7/step_0/memory.stat",
                "cache 1\nhierarchical_memory_limit 419430400\n",
            ),
            (
                "/sys/fs/cgroup/memory/slurm/job_7/memory.limit_in_bytes",
                "419430400\n",
            ),
            (
                "/sys/fs/cgroup/memory/memory.limit_in_bytes",
                "9223372036854771712\n",
            ),
            (
                "/sys/fs/cgroup/unified/user/job_7/step_0/memory.max",
                "max\n",
            ),
            (
                "/sys/fs/cgroup/unified/user/job_7/memory.max",
                "1073741824\n",
            ),
        ]
        .into();
        let read = |p: &str| files.get(p).map(|s| s.to_string());
        let got = cgroup_limits(cgroup, mountinfo, &read);
        let sources: Vec<&str> = got.iter().map(|l| l.source.as_str()).collect();
        assert_eq!(
            sources,
            [
                "cgroup v1 memory.limit_in_bytes of /slurm/job_7",
                "cgroup v1 hierarchical_memory_limit of /slurm/job_7/step_0",
                "cgroup v2 memory.max of /user/job_7",
            ],
            "{got:?}"
        );
        assert_eq!(got[0].bytes, 400 << 20);
        assert_eq!(got[2].bytes, 1 << 30);
        // A container that sees its own cgroup as the root of the mount.
        let inside = "36 32 0:33 /slurm/job_7 /sys/fs/cgroup/memory rw - cgroup cgroup rw,memory\n";
        let files2: std::collections::HashMap<&str, &str> = [(
            "/sys/fs/cgroup/memory/step_0/memory.limit_in_bytes",
            "104857600\n",
        )]
        .into();
        let read2 = |p: &str| files2.get(p).map(|s| s.to_string());
        let got = cgroup_limits(cgroup, inside, &read2);
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!(got[0].bytes, 100 << 20);
    }

    #[test]
    fn address_space_limits_count_what_is_mapped_already() {
        let sc = Scenario::preset("refraction", &[]).unwrap();
        let limits = "Limit                     Soft Limit           Hard Limit           Units\n\
Max data size             unlimited            unlimited            bytes\n\
Max address space         4294967296           unlimited            bytes\n";
        let status = |vm_gib: u64| {
            format!(
                "VmPeak: 1 kB\nVmSize:\t {} kB\nVmData: 100 kB\n",
                vm_gib << 20
            )
        };
        let gib = 2f64.powi(30);
        assert!(check_address_space(&sc, 1.0 * gib, limits, &status(1)).is_ok());
        let e = check_address_space(&sc, 2.0 * gib, limits, &status(3)).unwrap_err();
        assert!(e.to_string().contains("RLIMIT_AS"), "{e}");
        assert!(e.is_input_error());
        let none = "Max address space         unlimited            unlimited            bytes\n";
        assert!(check_address_space(&sc, 1e15, none, &status(3)).is_ok());
        assert_eq!(rlimit(limits, "Max address space"), Some(4 << 30));
        assert_eq!(rlimit(limits, "Max data size"), None);
    }
}
