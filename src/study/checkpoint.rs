//! Checkpoint: a run's in-progress state on disk, so that a run killed by
//! `kill -9`, a power cut or a lost GPU continues where it stopped
//! (`shearzone resume OUT`) and ends with the same bytes as a run that was
//! never interrupted.
//!
//! A checkpoint is the folder `.NAME.partial` beside OUT, with
//! - `state-<done>.bin`: the accumulator's integers after realizations
//!   `[0, done)` ([`crate::engine::ensemble::Accumulator::to_bytes`]);
//! - `manifest.json`: format, program version, the scenario as TOML, `done`,
//!   the state file's name, length and CRC-32, and the CRC-32 of the TOML.
//!
//! Saving writes and fsyncs the new state file first, then replaces the
//! manifest atomically (write, fsync, rename, fsync the folder), then removes
//! older state files: at every instant the manifest names a complete state
//! whose checksum it holds. Loading refuses a manifest of another format or
//! version, a scenario text that does not match its checksum, and a state
//! file of the wrong length or checksum, each with exit code 2 and the reason.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::engine::ensemble::Accumulator;
use crate::error::{Error, Result};
use crate::scenario::Scenario;

/// Version of the checkpoint layout.
const FORMAT: u32 = 1;

/// What `manifest.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Layout version (1).
    pub format: u32,
    /// The program version that wrote it.
    pub version: String,
    /// The scenario, as TOML.
    pub scenario_toml: String,
    /// CRC-32 of `scenario_toml`.
    pub scenario_crc32: u32,
    /// The part of the ensemble the run computes, `[start, end)`.
    pub start: u64,
    /// End of the part.
    pub end: u64,
    /// Realizations `[start, done)` are in the state.
    pub done: u64,
    /// The state file, relative to the checkpoint folder.
    pub state_file: String,
    /// Its length in bytes.
    pub state_bytes: u64,
    /// Its CRC-32.
    pub state_crc32: u32,
    /// The settings of the run that saved it, which `resume` keeps unless
    /// given again (absent in checkpoints of older versions).
    #[serde(default)]
    pub settings: Option<RunSettings>,
}

/// The settings of an interrupted run that `resume` keeps: the backend as
/// the user asked for it, the device list, threads, figure format and
/// checkpoint interval.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSettings {
    /// `--backend`: `auto`, `cpu` or `gpu`.
    pub backend: String,
    /// `--adapter`.
    pub adapter: Option<String>,
    /// `--device`, as a list (`0,1,cpu`).
    pub devices: Option<String>,
    /// `--threads` (0: the default budget).
    pub threads: usize,
    /// `--device-weights`.
    pub device_weights: bool,
    /// `--figure-format`.
    pub figure_format: crate::figure::FigureFormat,
    /// `--checkpoint-every` in seconds (0: only when stopped).
    pub checkpoint_every_s: f64,
}

/// A checkpoint folder (it need not exist yet).
#[derive(Clone, Debug)]
pub struct Checkpoint {
    dir: PathBuf,
    settings: Option<RunSettings>,
}

fn bad(dir: &Path, why: impl std::fmt::Display) -> Error {
    Error::Usage(format!(
        "checkpoint {}: {why}; it cannot be resumed (run again with --force to start over)",
        dir.display()
    ))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = File::create(path).map_err(|e| Error::io(path, e))?;
    f.write_all(bytes).map_err(|e| Error::io(path, e))?;
    f.sync_all().map_err(|e| Error::io(path, e))
}

impl Checkpoint {
    /// The checkpoint kept in `dir`.
    pub fn at(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: dir.into(),
            settings: None,
        }
    }

    /// The same checkpoint, saving `settings` in its manifest.
    pub fn with_settings(self, settings: RunSettings) -> Self {
        Self {
            settings: Some(settings),
            ..self
        }
    }

    /// Its folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Whether a checkpoint has been saved here.
    pub fn exists(&self) -> bool {
        self.dir.join("manifest.json").is_file()
    }

    /// Saves the state of `acc` after realizations `[part.start, done)` of
    /// `sc`, in a run of the part `part` of the ensemble.
    pub fn save(
        &self,
        sc: &Scenario,
        acc: &Accumulator,
        part: &std::ops::Range<u64>,
        done: u64,
    ) -> Result<()> {
        self.save_state(sc, &acc.try_to_bytes()?, part, done)
    }

    /// [`Checkpoint::save`] of a state already serialized
    /// ([`Accumulator::to_bytes`], the bytes of `ensemble.bin`): what a run
    /// saves before its final write, so that a stop or a kill during the
    /// write loses nothing.
    pub fn save_state(
        &self,
        sc: &Scenario,
        state: &[u8],
        part: &std::ops::Range<u64>,
        done: u64,
    ) -> Result<()> {
        fs::create_dir_all(&self.dir).map_err(|e| Error::io(&self.dir, e))?;
        let state_file = format!("state-{done}.bin");
        write_synced(&self.dir.join(&state_file), state)?;
        let toml = sc.to_toml();
        let manifest = Manifest {
            format: FORMAT,
            version: env!("CARGO_PKG_VERSION").into(),
            scenario_crc32: crc32fast::hash(toml.as_bytes()),
            scenario_toml: toml,
            start: part.start,
            end: part.end,
            done,
            state_bytes: state.len() as u64,
            state_crc32: crc32fast::hash(state),
            state_file: state_file.clone(),
            settings: self.settings.clone(),
        };
        let text = serde_json::to_string_pretty(&manifest)
            .map_err(|e| Error::Runtime(format!("checkpoint manifest: {e}")))?;
        let tmp = self.dir.join("manifest.json.tmp");
        write_synced(&tmp, text.as_bytes())?;
        let path = self.dir.join("manifest.json");
        fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))?;
        if let Ok(d) = File::open(&self.dir) {
            let _ = d.sync_all();
        }
        for e in fs::read_dir(&self.dir).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("state-") && name != state_file {
                let _ = fs::remove_file(e.path());
            }
        }
        Ok(())
    }

    /// The settings the manifest records, reading nothing else (the state
    /// may be gigabytes); `None` without a readable manifest or settings.
    pub fn settings(&self) -> Option<RunSettings> {
        let text = fs::read_to_string(self.dir.join("manifest.json")).ok()?;
        serde_json::from_str::<Manifest>(&text).ok()?.settings
    }

    /// Reads and checks the manifest and the state it names.
    pub fn load(&self) -> Result<(Manifest, Vec<u8>)> {
        let path = self.dir.join("manifest.json");
        let text = fs::read_to_string(&path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                Error::Usage(format!(
                    "no checkpoint at {} (nothing to resume)",
                    self.dir.display()
                ))
            } else {
                Error::io(&path, e)
            }
        })?;
        let m: Manifest =
            serde_json::from_str(&text).map_err(|e| bad(&self.dir, format!("manifest: {e}")))?;
        if m.format != FORMAT {
            return Err(bad(
                &self.dir,
                format!("layout {} (this program reads {FORMAT})", m.format),
            ));
        }
        if m.version != env!("CARGO_PKG_VERSION") {
            return Err(bad(
                &self.dir,
                format!(
                    "written by shearzone {}, this is {}",
                    m.version,
                    env!("CARGO_PKG_VERSION")
                ),
            ));
        }
        if crc32fast::hash(m.scenario_toml.as_bytes()) != m.scenario_crc32 {
            return Err(bad(
                &self.dir,
                "the scenario text does not match its checksum",
            ));
        }
        if m.state_file.contains(['/', '\\']) || m.state_file.starts_with('.') {
            return Err(bad(
                &self.dir,
                "the manifest names a state outside the folder",
            ));
        }
        let spath = self.dir.join(&m.state_file);
        let state =
            fs::read(&spath).map_err(|e| bad(&self.dir, format!("{}: {e}", spath.display())))?;
        if state.len() as u64 != m.state_bytes || crc32fast::hash(&state) != m.state_crc32 {
            return Err(bad(
                &self.dir,
                format!("{} has a bad length or checksum", m.state_file),
            ));
        }
        Ok((m, state))
    }

    /// Deletes the checkpoint (after the complete result is in place).
    pub fn remove(&self) -> Result<()> {
        match fs::remove_dir_all(&self.dir) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(&self.dir, e)),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::raster::Grid;

    fn setup() -> (tempfile::TempDir, Checkpoint, Scenario, Accumulator) {
        let d = tempfile::tempdir().unwrap();
        let c = Checkpoint::at(d.path().join(".r.partial"));
        let sc = Scenario::preset("homogeneous", &[])
            .unwrap()
            .derive(|s| s.ensemble.realizations = 30)
            .unwrap();
        let acc = Accumulator::new(&sc, Grid::new(&sc));
        (d, c, sc, acc)
    }

    #[test]
    fn saves_atomically_and_loads_what_it_saved() {
        let (_d, c, sc, acc) = setup();
        assert!(!c.exists());
        c.save(&sc, &acc, &(0..30), 10).unwrap();
        c.save(&sc, &acc, &(0..30), 20).unwrap();
        let (m, state) = c.load().unwrap();
        assert_eq!(m.done, 20);
        assert_eq!(state, acc.to_bytes());
        assert_eq!(
            Scenario::from_toml(&m.scenario_toml, None, &[]).unwrap(),
            sc
        );
        // Only the newest state file is kept.
        let files: Vec<_> = fs::read_dir(c.dir()).unwrap().flatten().collect();
        assert_eq!(files.len(), 2, "{files:?}");
        c.remove().unwrap();
        assert!(!c.dir().exists());
    }

    #[test]
    fn refuses_a_corrupt_state_another_version_or_an_edited_scenario() {
        let (_d, c, sc, acc) = setup();
        c.save(&sc, &acc, &(0..30), 5).unwrap();
        let state = c.dir().join("state-5.bin");
        let mut bytes = fs::read(&state).unwrap();
        bytes[20] ^= 1;
        fs::write(&state, &bytes).unwrap();
        let e = c.load().unwrap_err();
        assert!(
            e.to_string().contains("checksum") && e.is_input_error(),
            "{e}"
        );

        c.save(&sc, &acc, &(0..30), 6).unwrap();
        let mpath = c.dir().join("manifest.json");
        let text = fs::read_to_string(&mpath).unwrap();
        let this = format!("\"{}\"", env!("CARGO_PKG_VERSION"));
        fs::write(&mpath, text.replace(&this, "\"0.0.0-older\"")).unwrap();
        assert!(c.load().unwrap_err().to_string().contains("written by"));
        fs::write(&mpath, text.replace("homogeneous", "homogeneous2")).unwrap();
        assert!(c.load().unwrap_err().to_string().contains("scenario text"));
    }
}
