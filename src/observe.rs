//! Watching a run as it happens: the [`RunObserver`] the main job
//! ([`crate::main_job`]) and the demonstrations ([`crate::demos`]) call at
//! every trial, control step and recorded episode, and [`open_rerun`], which
//! opens the Rerun recorder (`--rerun FILE.rrd`, `--rerun-spawn`) when the
//! crate is built with the `rerun` feature and says how to get it otherwise.
//!
//! The loop itself ([`crate::system::run_autonomous_trial`]) knows nothing of
//! observers: it calls its [`crate::system::StepHook`], and the jobs forward
//! each step to their observer from there.

use crate::system::{StepDetail, StepLog};
use crate::Error;
use image::RgbImage;
use nti_sim::EpisodeRecord;
use std::path::PathBuf;

/// Something that watches trials and episodes (a recorder, a viewer). Every
/// method has an empty default; errors are kept by the observer and returned
/// by [`RunObserver::finish`], so that a recorder failing never stops the
/// arm's loop in the middle of a step.
pub trait RunObserver {
    /// A trial (autonomous) or an episode (demonstration) begins: its
    /// position in the run (0-based), its phantom seed and what runs it (the
    /// policy, the operator).
    fn begin(&mut self, index: usize, seed: u64, what: &str) {
        let _ = (index, seed, what);
    }
    /// One control step of an autonomous trial, as the loop's
    /// [`crate::system::StepHook`] sees it.
    fn step(&mut self, log: &StepLog, frame: &RgbImage, detail: &StepDetail<'_>) {
        let _ = (log, frame, detail);
    }
    /// A demonstration recorded on the phantom, every control step of it
    /// (called once the episode is complete).
    fn episode(&mut self, record: &EpisodeRecord) {
        let _ = record;
    }
    /// The trial or episode begun last ended, with its outcome in words.
    fn end(&mut self, outcome: &str) {
        let _ = outcome;
    }
    /// Flush what was observed; the first error of the run, if any.
    fn finish(&mut self) -> Result<(), Error> {
        Ok(())
    }
}

/// The observer that watches nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoObserver;

impl RunObserver for NoObserver {}

/// Where a Rerun recording goes (the examples' `--rerun FILE.rrd` and
/// `--rerun-spawn`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunTarget {
    /// An `.rrd` file, for `rerun FILE.rrd` later.
    File(PathBuf),
    /// A live viewer: the `rerun` executable on `PATH` is started (or the
    /// one already listening is used) and the run streams to it.
    Spawn,
}

impl RerunTarget {
    /// The target of the examples' flags: `--rerun FILE` or `--rerun-spawn`
    /// (not both), or `None` for neither.
    pub fn from_flags(file: Option<PathBuf>, spawn: bool) -> Result<Option<Self>, Error> {
        match (file, spawn) {
            (Some(_), true) => Err(Error::Config(
                "--rerun FILE.rrd and --rerun-spawn: give one of them".into(),
            )),
            (Some(f), false) => Ok(Some(RerunTarget::File(f))),
            (None, true) => Ok(Some(RerunTarget::Spawn)),
            (None, false) => Ok(None),
        }
    }
}

/// The observer of a run: [`NoObserver`] without a target, the Rerun
/// recorder (`nti::rerun_log::RerunLog`, built with the `rerun` feature; application id `app`) with one.
/// Built without the `rerun` feature, a target is an error that says how to
/// build with it.
pub fn open_rerun(target: Option<&RerunTarget>, app: &str) -> Result<Box<dyn RunObserver>, Error> {
    let Some(target) = target else {
        return Ok(Box::new(NoObserver));
    };
    #[cfg(feature = "rerun")]
    {
        Ok(Box::new(crate::rerun_log::RerunLog::open(app, target)?))
    }
    #[cfg(not(feature = "rerun"))]
    {
        let flag = match target {
            RerunTarget::File(_) => "--rerun",
            RerunTarget::Spawn => "--rerun-spawn",
        };
        Err(Error::Config(format!(
            "{flag} needs the `rerun` feature: build with `--features rerun` \
             (cargo run --release --features rerun --example {app} -- {flag} …)"
        )))
    }
}

/// The examples' Rerun flags, `--rerun FILE.rrd` and `--rerun-spawn` (a clap
/// argument group, flattened into `autonomous_nti`'s, `collect_demos`' and
/// `sim_demo`'s parsers; each field's documentation is its `--help` line).
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct RerunArgs {
    /// Record the run to a Rerun file, FILE.rrd, to open with `rerun FILE.rrd` (needs
    /// `--features rerun`).
    #[arg(long, value_name = "FILE.rrd")]
    pub rerun: Option<PathBuf>,
    /// Stream the run to a live Rerun viewer, the `rerun` executable on PATH (needs
    /// `--features rerun`).
    #[arg(long, conflicts_with = "rerun")]
    pub rerun_spawn: bool,
}

impl RerunArgs {
    /// Whether either flag was given.
    pub fn requested(&self) -> bool {
        self.rerun.is_some() || self.rerun_spawn
    }

    /// The run's observer ([`observer_from_flags`]; application id `app`).
    pub fn observer(self, app: &str) -> Result<Box<dyn RunObserver>, Error> {
        observer_from_flags(self.rerun, self.rerun_spawn, app)
    }
}

/// The observer of the examples' `--rerun FILE.rrd` / `--rerun-spawn` flags
/// ([`RerunTarget::from_flags`], then [`open_rerun`]).
pub fn observer_from_flags(
    file: Option<PathBuf>,
    spawn: bool,
    app: &str,
) -> Result<Box<dyn RunObserver>, Error> {
    open_rerun(RerunTarget::from_flags(file, spawn)?.as_ref(), app)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_flags_are_refused_and_each_alone_is_its_target() {
        let f = PathBuf::from("run.rrd");
        assert!(RerunTarget::from_flags(Some(f.clone()), true).is_err());
        assert_eq!(
            RerunTarget::from_flags(Some(f.clone()), false).unwrap(),
            Some(RerunTarget::File(f))
        );
        assert_eq!(
            RerunTarget::from_flags(None, true).unwrap(),
            Some(RerunTarget::Spawn)
        );
        assert_eq!(RerunTarget::from_flags(None, false).unwrap(), None);
        assert!(open_rerun(None, "autonomous_nti").is_ok());
    }

    #[test]
    fn the_rerun_flags_parse_as_a_group_and_exclude_each_other() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            rerun: RerunArgs,
        }
        let none = Cli::try_parse_from(["x"]).unwrap().rerun;
        assert!(!none.requested());
        assert_eq!(none, RerunArgs::default());
        let file = Cli::try_parse_from(["x", "--rerun", "run.rrd"])
            .unwrap()
            .rerun;
        assert!(file.requested());
        assert_eq!(file.rerun.as_deref(), Some(std::path::Path::new("run.rrd")));
        let spawn = Cli::try_parse_from(["x", "--rerun-spawn"]).unwrap().rerun;
        assert!(spawn.requested() && spawn.rerun_spawn);
        let both = Cli::try_parse_from(["x", "--rerun", "run.rrd", "--rerun-spawn"]);
        assert!(both.is_err());
        assert!(none.observer("autonomous_nti").is_ok());
    }

    #[cfg(not(feature = "rerun"))]
    #[test]
    fn without_the_feature_a_target_says_to_build_with_it() {
        let target = RerunTarget::File("run.rrd".into());
        let err = open_rerun(Some(&target), "autonomous_nti")
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("--features rerun") && err.contains("--rerun"),
            "{err}"
        );
        assert!(!std::path::Path::new("run.rrd").exists());
    }
}
