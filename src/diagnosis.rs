//! **Diagnostics, never a policy input**: where a closed-loop trial on the phantom went
//! wrong, read from the phantom's hidden state.
//!
//! A trial's own log says *that* the safety layer halted at 8 N; it does not say where
//! the tube was pressed, how deep the tip was, or whether the experienced operator
//! would have pushed on. [`run_diagnosed_trials`] runs the same trials as
//! [`crate::experiment::run_trials`] (the same actions, the same ends: the probe only
//! reads) and keeps, per trial, a [`TrialDiagnosis`]: the tube at its last step and at
//! the step of its largest end-effector force ([`TubeSnapshot`]), each with the load on
//! every kind of wall ([`WallLoads`]) and the steady experienced operator's plan from
//! that state ([`crate::experiment::DaggerLabel::Plan`]), and at every step the tip's
//! progress, the increment sent and that plan. [`TrialDiagnosis::sent_below`] sums how
//! far the arm moved while the tube was still shallow, and [`operator_sent_below`] gives
//! the same sum for a scripted operator on the same seeds, the yardstick (docs/policy.md,
//! seventeenth sitting: a swing begun in the nose is the policy's leading failure).
//! [`NostrilPeaks`] says where the nostril was loaded (each channel's peak with the tip's
//! region then, and each region's peaks), for a policy's trial
//! ([`TrialDiagnosis::nostril_peaks`]) and for a scripted operator's on the same seeds
//! ([`operator_nostril_peaks`]): which phase a policy's excess over the operator comes
//! from (docs/policy.md, nineteenth sitting).
//!
//! ```
//! use nti::diagnosis::WallLoads;
//! use nti::sim::{Phantom, PhantomConfig};
//! // A phantom at rest: the tube touches no wall yet.
//! let phantom = Phantom::new(PhantomConfig::default(), 7).unwrap();
//! let loads = WallLoads::of(&phantom);
//! assert_eq!(loads.total_n(), 0.0);
//! assert!(loads.largest.is_none());
//! ```

use crate::experiment::{dagger_expert, DaggerLabeller};
use crate::perception::Perception;
use crate::system::{policy_increment, run_shared_phantom_trial, StepLog, TrialConfig, TrialLog};
use crate::Error;
use nti_core::{IncrementLimits, ProsthesisSample, Stamped};
use nti_policy::{Observation, Policy, PolicyAction, PolicyError};
use nti_sim::{
    CameraConfig, Controller, OperatorKind, Phantom, PhantomConfig, Region, ScriptedOperator,
    WallKind,
};
use serde::{Deserialize, Serialize};
use std::cell::{Cell, RefCell};
use std::ops::Range;
use std::rc::Rc;

/// The normal force the tube puts on each kind of wall (last physics sub-step), newtons,
/// and the single contact that carries the most.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct WallLoads {
    /// The face around the nostril.
    pub face_n: f64,
    /// The nostril ring (the 3-D sensor).
    pub nostril_n: f64,
    /// Rigid printed walls that carry no sensor.
    pub rigid_n: f64,
    /// The nasal roof near the sphenoid (F1).
    pub sphenoid_n: f64,
    /// The posterior pharyngeal wall (F2).
    pub posterior_pharynx_n: f64,
    /// The collapsed oesophagus.
    pub oesophagus_n: f64,
    /// The contact with the largest normal force, if any.
    pub largest: Option<LargestContact>,
}

/// One contact of the tube with a wall.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LargestContact {
    /// Rod node (1 next to the gripper, `nodes` the tip).
    pub node: usize,
    /// Rod nodes in all, so `node == nodes` is the tip.
    pub nodes: usize,
    /// The wall's kind.
    pub kind: WallKind,
    /// Its normal force, newtons.
    pub normal_n: f64,
}

impl WallLoads {
    /// The loads of `phantom`'s tube now.
    pub fn of(phantom: &Phantom) -> Self {
        let rod = phantom.rod();
        let mut loads = WallLoads::default();
        for c in &rod.contacts {
            let slot = match c.kind {
                WallKind::Face => &mut loads.face_n,
                WallKind::Nostril => &mut loads.nostril_n,
                WallKind::Rigid => &mut loads.rigid_n,
                WallKind::Sphenoid => &mut loads.sphenoid_n,
                WallKind::PosteriorPharynx => &mut loads.posterior_pharynx_n,
                WallKind::Oesophagus => &mut loads.oesophagus_n,
            };
            *slot += c.normal_force_n;
            if loads.largest.is_none_or(|l| c.normal_force_n > l.normal_n) {
                loads.largest = Some(LargestContact {
                    node: c.node,
                    nodes: rod.phi.len(),
                    kind: c.kind,
                    normal_n: c.normal_force_n,
                });
            }
        }
        loads
    }

    /// The sum over every wall, newtons.
    pub fn total_n(&self) -> f64 {
        self.face_n
            + self.nostril_n
            + self.rigid_n
            + self.sphenoid_n
            + self.posterior_pharynx_n
            + self.oesophagus_n
    }
}

/// The tube at one control step, as the phantom knows it and the policy does not.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TubeSnapshot {
    /// Control step (0 = the first).
    pub step: usize,
    /// The arm's time at the start of the step, seconds (the prosthesis samples' clock).
    #[serde(default)]
    pub time_s: f64,
    /// The tip's region.
    pub region: Region,
    /// The tip's progress along the airway's centreline, metres (0 at the face plane).
    pub tip_progress_m: f64,
    /// Tube length past the nostril, metres ([`Phantom::inserted_length_m`]). Meaningless
    /// once the tip has come out of the nose: it is measured from the tube's first
    /// crossing of the nostril plane, wherever that is (along the face, for instance);
    /// [`TubeSnapshot::tip_progress_m`] says where the tip is.
    pub inserted_length_m: f64,
    /// Magnitude of the measured end-effector force the safety layer checked, newtons.
    pub ee_force_n: f64,
    /// The load on each wall.
    pub loads: WallLoads,
    /// The increment the policy asked for `[dx, dz, dθ]` (m, m, rad), before the
    /// loop's clamping and the safety layer's verdict.
    pub wanted: [f64; 3],
    /// The increment the loop sent (clamped; zero on a halt).
    pub action: [f64; 3],
    /// The steady experienced operator's plan from the same state `[dx, dz, dθ]`
    /// ([`crate::experiment::DaggerLabel::Plan`]).
    pub expert: [f64; 3],
    /// The policy's ensembled confidence.
    pub confidence: f32,
}

/// Where one trial went: its deepest point and the tube at the two steps that tell most.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialDiagnosis {
    /// The deepest tip progress of the trial, metres.
    pub deepest_progress_m: f64,
    /// The tip's region at that point.
    pub deepest_region: Region,
    /// The tip's progress at every control step, metres: how it went in, and whether it
    /// came out again.
    pub progress_m: Vec<f64>,
    /// The increment sent at every control step `[dx, dz, dθ]` (m, m, rad).
    pub sent: Vec<[f64; 3]>,
    /// The steady experienced operator's plan at every control step, from the state the
    /// policy acted on (see [`TubeSnapshot::expert`]).
    pub expert: Vec<[f64; 3]>,
    /// The last control step (the halting one, for a halt).
    pub last: TubeSnapshot,
    /// The step of the largest measured end-effector force.
    pub at_peak_ee_force: TubeSnapshot,
    /// Where the tip was when each nostril channel peaked, and each channel's peak per
    /// region ([`NostrilPeaks`]); `None` for a trial without prosthesis samples (and in
    /// diagnoses written before it existed).
    #[serde(default)]
    pub nostril_peaks: Option<NostrilPeaks>,
}

impl TrialDiagnosis {
    /// The diagnosis of a trial's snapshots, `None` for a trial without a control step.
    pub fn of(snapshots: &[TubeSnapshot]) -> Option<Self> {
        let last = *snapshots.last()?;
        let deepest = snapshots
            .iter()
            .max_by(|a, b| a.tip_progress_m.total_cmp(&b.tip_progress_m))?;
        let peak = snapshots
            .iter()
            .max_by(|a, b| a.ee_force_n.total_cmp(&b.ee_force_n))?;
        Some(TrialDiagnosis {
            deepest_progress_m: deepest.tip_progress_m,
            deepest_region: deepest.region,
            progress_m: snapshots.iter().map(|s| s.tip_progress_m).collect(),
            sent: snapshots.iter().map(|s| s.action).collect(),
            expert: snapshots.iter().map(|s| s.expert).collect(),
            last,
            at_peak_ee_force: *peak,
            nostril_peaks: None,
        })
    }

    /// The diagnosis of a trial's snapshots with its [`NostrilPeaks`] read from the
    /// trial's prosthesis samples.
    pub fn of_trial(
        snapshots: &[TubeSnapshot],
        samples: &[Stamped<ProsthesisSample>],
    ) -> Option<Self> {
        let places: Vec<StepPlace> = snapshots
            .iter()
            .map(|s| StepPlace {
                time_s: s.time_s,
                tip_progress_m: s.tip_progress_m,
                region: s.region,
            })
            .collect();
        let mut d = Self::of(snapshots)?;
        d.nostril_peaks = NostrilPeaks::of(samples, &places);
        Some(d)
    }

    /// The sum `[dx, dz, dθ]` of the increments sent over the steps that began with the
    /// tip less than `progress_m` along the airway: how far the arm moved while the
    /// tube was still that shallow (a swing begun in the nose shows as a large dz).
    pub fn sent_below(&self, progress_m: f64) -> [f64; 3] {
        sum_below(&self.progress_m, &self.sent, progress_m)
    }
}

fn sum_below(progress_m: &[f64], sent: &[[f64; 3]], below_m: f64) -> [f64; 3] {
    let mut sum = [0.0; 3];
    for (_, a) in progress_m.iter().zip(sent).filter(|(p, _)| **p < below_m) {
        for (s, v) in sum.iter_mut().zip(a) {
            *s += v;
        }
    }
    sum
}

/// Where the tip was at one control step: what [`NostrilPeaks`] files a sample under.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepPlace {
    /// The step's start, seconds (the prosthesis samples' clock).
    pub time_s: f64,
    /// The tip's progress along the airway's centreline, metres.
    pub tip_progress_m: f64,
    /// The tip's region.
    pub region: Region,
}

/// The largest reading of one nostril channel in a trial and where the tip was then.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PeakAt {
    /// The largest absolute reading, newtons (the evaluation's peak).
    pub peak_n: f64,
    /// When it was read, seconds.
    pub time_s: f64,
    /// The tip's progress at the start of that control step, metres.
    pub tip_progress_m: f64,
    /// The tip's region then.
    pub region: Region,
}

/// The nostril channels' peaks of one region of the airway.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegionPeaks {
    /// The tip's region.
    pub region: Region,
    /// The largest absolute Fx, Fy, Fz read while the tip was there, newtons.
    pub peak_n: [f64; 3],
    /// Time spent there, seconds (the control steps that began there).
    pub duration_s: f64,
}

/// **Where the nostril is loaded**: the peak of each nostril channel (Fx, Fy, Fz) of a
/// trial with the tip's place at that moment, and each channel's peak per region the tip
/// passed through. A policy and an operator with the same mean peak may load the
/// nostril in different phases; comparing [`NostrilPeaks::by_region`] on the same seeds
/// says which phase a policy's excess comes from.
///
/// Each sample is filed under the last control step that began at or before it (samples
/// before the first step under the first); a sample with a non-finite channel is skipped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NostrilPeaks {
    /// Fx, Fy, Fz: the trial's peak and where the tip was.
    pub overall: [PeakAt; 3],
    /// One entry per region with at least one step, in the order first reached.
    pub by_region: Vec<RegionPeaks>,
}

impl NostrilPeaks {
    /// The peaks of `samples` filed under `steps` (in time order); `None` without a step
    /// or without a finite sample.
    pub fn of(samples: &[Stamped<ProsthesisSample>], steps: &[StepPlace]) -> Option<Self> {
        let first = steps.first()?;
        let blank = PeakAt {
            peak_n: -1.0,
            time_s: 0.0,
            tip_progress_m: first.tip_progress_m,
            region: first.region,
        };
        let mut overall = [blank; 3];
        // The last step lasts until the last sample read.
        let end_s = samples
            .iter()
            .map(|s| s.time_s)
            .filter(|t| t.is_finite())
            .fold(steps[steps.len() - 1].time_s, f64::max);
        let mut by_region: Vec<RegionPeaks> = Vec::new();
        for (k, s) in steps.iter().enumerate() {
            let next = steps.get(k + 1).map_or(end_s, |n| n.time_s);
            match by_region.iter_mut().find(|r| r.region == s.region) {
                Some(r) => r.duration_s += next - s.time_s,
                None => by_region.push(RegionPeaks {
                    region: s.region,
                    peak_n: [0.0; 3],
                    duration_s: next - s.time_s,
                }),
            }
        }
        let mut any = false;
        let mut k = 0;
        for sample in samples {
            let f = &sample.value.forces_n[..3];
            if !sample.time_s.is_finite() || f.iter().any(|v| !v.is_finite()) {
                continue;
            }
            while k + 1 < steps.len() && steps[k + 1].time_s <= sample.time_s {
                k += 1;
            }
            let place = &steps[k];
            any = true;
            let region = by_region
                .iter_mut()
                .find(|r| r.region == place.region)
                .expect("every step's region is listed");
            for c in 0..3 {
                let v = f[c].abs();
                region.peak_n[c] = region.peak_n[c].max(v);
                if v > overall[c].peak_n {
                    overall[c] = PeakAt {
                        peak_n: v,
                        time_s: sample.time_s,
                        tip_progress_m: place.tip_progress_m,
                        region: place.region,
                    };
                }
            }
        }
        any.then_some(NostrilPeaks { overall, by_region })
    }
}

/// One scripted-operator trial with its [`NostrilPeaks`]: the yardstick for a policy's
/// on the same seeds ([`operator_nostril_peaks`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorTrial {
    /// The trial's seed.
    pub seed: u64,
    /// Whether the phantom's judge called it a success.
    pub success: bool,
    /// How it ended, in words (`success` or the failure mode).
    pub end: String,
    /// Force metrics of the prosthesis trace, as the evaluation scores it.
    pub metrics: nti_forces::TraceMetrics,
    /// Where the nostril was loaded.
    pub nostril_peaks: Option<NostrilPeaks>,
}

/// The scripted operator `kind` on `seeds`, as the evaluation runs it (the phantom's
/// own episode loop, [`nti_sim::run_episode`], without rendering), with the tip's place
/// at every step for [`NostrilPeaks`].
pub fn operator_nostril_peaks(
    phantom: &PhantomConfig,
    kind: OperatorKind,
    seeds: Range<u64>,
) -> Result<Vec<OperatorTrial>, Error> {
    let mut out = Vec::new();
    for seed in seeds {
        let mut driver = PlacedOperator {
            inner: ScriptedOperator::new(kind, seed),
            places: Vec::new(),
        };
        let options = nti_sim::EpisodeOptions {
            render: false,
            ..Default::default()
        };
        let rec = nti_sim::run_episode(phantom, seed, &mut driver, &options)?;
        let end = match rec.outcome.failure {
            None => "success".to_string(),
            Some(f) => format!("{f:?}"),
        };
        out.push(OperatorTrial {
            seed,
            success: rec.outcome.success,
            end,
            nostril_peaks: NostrilPeaks::of(&rec.samples, &driver.places),
            metrics: rec.outcome.metrics,
        });
    }
    Ok(out)
}

/// A scripted operator that notes where the tip is each time it is asked to act.
struct PlacedOperator {
    inner: ScriptedOperator,
    places: Vec<StepPlace>,
}

impl Controller for PlacedOperator {
    fn act(&mut self, phantom: &Phantom) -> nti_core::PoseIncrement {
        let state = phantom.privileged();
        self.places.push(StepPlace {
            time_s: phantom.time_s(),
            tip_progress_m: state.tip_progress_m,
            region: state.region,
        });
        self.inner.act(phantom)
    }
}

/// [`TrialDiagnosis::sent_below`] for a scripted operator driving alone, one sum per
/// seed (its increments clamped to `limits`, as the loop would; at most `max_steps`
/// steps, until the phantom's judge ends the episode): the yardstick for a policy's.
pub fn operator_sent_below(
    phantom: &PhantomConfig,
    kind: OperatorKind,
    seeds: Range<u64>,
    limits: &IncrementLimits,
    max_steps: usize,
    progress_m: f64,
) -> Result<Vec<[f64; 3]>, Error> {
    let mut out = Vec::new();
    for seed in seeds {
        let mut p = Phantom::new(*phantom, seed)?;
        let mut op = ScriptedOperator::new(kind, seed);
        let (mut progress, mut sent) = (Vec::new(), Vec::new());
        for _ in 0..max_steps {
            let inc = op.act(&p).clamped(limits);
            progress.push(p.privileged().tip_progress_m);
            sent.push(inc.to_array());
            p.step(inc)?;
            if nti_sim::termination(&p).is_some() {
                break;
            }
        }
        out.push(sum_below(&progress, &sent, progress_m));
    }
    Ok(out)
}

/// [`crate::experiment::run_trials`] with a [`TrialDiagnosis`] per trial (`None` for a
/// trial that ended before its first control step). The policy drives every step; the
/// expert only labels, so the trials end as they would without the probe.
pub fn run_diagnosed_trials(
    policy: &mut dyn Policy,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seeds: Range<u64>,
    config: &TrialConfig,
) -> Result<Vec<(u64, TrialLog, Option<TrialDiagnosis>)>, Error> {
    let mut out = Vec::new();
    for seed in seeds {
        let shared = nti_sim::share(Phantom::new(*phantom, seed)?);
        let mut asked = Asked {
            inner: &mut *policy,
            last: Rc::new(Cell::new([0.0; 3])),
        };
        let wanted = asked.last.clone();
        let mut labeller = DaggerLabeller::new(
            &mut asked,
            shared.clone(),
            dagger_expert(seed),
            config.limits,
        );
        let label = labeller.label();
        let snapshots = Rc::new(RefCell::new(Vec::<TubeSnapshot>::new()));
        let (seen, probed) = (snapshots.clone(), shared.clone());
        let mut hook = move |log: &StepLog, _: &image::RgbImage, _: &crate::system::StepDetail| {
            let p = probed.borrow();
            let state = p.privileged();
            let expert = label.get().unwrap_or_default();
            let mut list = seen.borrow_mut();
            let step = list.len();
            list.push(TubeSnapshot {
                step,
                time_s: log.time_s,
                region: state.region,
                tip_progress_m: state.tip_progress_m,
                inserted_length_m: p.inserted_length_m(),
                ee_force_n: log.ee_force.norm_n(),
                loads: WallLoads::of(&p),
                wanted: wanted.get(),
                action: log.action.to_array(),
                expert: expert.to_array(),
                confidence: log.confidence,
            });
        };
        let log =
            run_shared_phantom_trial(shared, &mut labeller, perception, camera, config, &mut hook)?;
        let diagnosis = TrialDiagnosis::of_trial(&snapshots.borrow(), &log.samples);
        out.push((seed, log, diagnosis));
    }
    Ok(out)
}

/// Passes `inner`'s actions through and keeps the latest one as asked.
struct Asked<'a> {
    inner: &'a mut dyn Policy,
    last: Rc<Cell<[f64; 3]>>,
}

impl Policy for Asked<'_> {
    fn reset(&mut self) {
        self.inner.reset();
    }

    fn act(&mut self, observation: &Observation) -> Result<PolicyAction, PolicyError> {
        let out = self.inner.act(observation)?;
        self.last.set(policy_increment(&out.action).to_array());
        Ok(out)
    }

    fn last_chunk(&self) -> Option<&nti_policy::ChunkPrediction> {
        self.inner.last_chunk()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snapshot(step: usize, progress: f64, ee: f64) -> TubeSnapshot {
        TubeSnapshot {
            step,
            time_s: step as f64 * 0.1,
            region: if progress < 0.08 {
                Region::Nasal
            } else {
                Region::Bend
            },
            tip_progress_m: progress,
            inserted_length_m: progress,
            ee_force_n: ee,
            loads: WallLoads::default(),
            wanted: [0.0; 3],
            action: [0.0; 3],
            expert: [0.0; 3],
            confidence: 1.0,
        }
    }

    #[test]
    fn the_sensed_walls_loads_are_the_phantoms_own_f1_and_f2() {
        use nti_sim::{Controller, OperatorKind, ScriptedOperator};
        // Drive the experienced operator until the tip presses the posterior wall.
        let mut p = Phantom::new(PhantomConfig::default(), 5).unwrap();
        let mut op = ScriptedOperator::new(OperatorKind::Experienced, 5);
        let mut seen_f2 = false;
        for _ in 0..200 {
            let inc = op.act(&p);
            p.step(inc).unwrap();
            let (loads, forces) = (WallLoads::of(&p), p.true_forces());
            assert!((loads.sphenoid_n - forces.f1_n).abs() < 1e-12);
            assert!((loads.posterior_pharynx_n - forces.f2_n).abs() < 1e-12);
            if loads.nostril_n == 0.0 {
                assert_eq!(forces.nostril_n, [0.0, 0.0]);
            }
            let largest = loads.largest.map_or(0.0, |l| l.normal_n);
            assert!(largest <= loads.total_n() + 1e-12);
            seen_f2 |= loads.posterior_pharynx_n > 0.3;
            if nti_sim::termination(&p).is_some() {
                break;
            }
        }
        assert!(seen_f2, "the tip did strike the posterior wall");
    }

    #[test]
    fn an_operators_motion_below_a_depth_is_its_sent_sum_and_grows_with_the_depth() {
        let (cfg, limits) = (PhantomConfig::default(), IncrementLimits::default());
        let kind = OperatorKind::Experienced;
        let shallow = operator_sent_below(&cfg, kind, 5..7, &limits, 250, 0.04).unwrap();
        let all = operator_sent_below(&cfg, kind, 5..7, &limits, 250, f64::INFINITY).unwrap();
        assert_eq!(shallow.len(), 2);
        for (s, a) in shallow.iter().zip(&all) {
            // Inserting means advancing: positive dx, more of it for the whole episode.
            assert!(s[0] > 0.0 && a[0] > s[0], "{s:?} {a:?}");
        }
        // The whole episode's sum is the pose it ends at less the pose it began at.
        let mut p = Phantom::new(cfg, 5).unwrap();
        let start = p.commanded_pose();
        let mut op = ScriptedOperator::new(kind, 5);
        for _ in 0..250 {
            p.step(op.act(&p).clamped(&limits)).unwrap();
            if nti_sim::termination(&p).is_some() {
                break;
            }
        }
        let end = p.commanded_pose();
        assert!((all[0][0] - (end.x_m - start.x_m)).abs() < 1e-9);
        assert!((all[0][1] - (end.z_m - start.z_m)).abs() < 1e-9);
    }

    fn sample(time_s: f64, fx: f64, fy: f64, fz: f64) -> Stamped<ProsthesisSample> {
        Stamped::new(time_s, ProsthesisSample::new([fx, fy, fz, 9.0, 9.0]))
    }

    fn place(time_s: f64, tip_progress_m: f64, region: Region) -> StepPlace {
        StepPlace {
            time_s,
            tip_progress_m,
            region,
        }
    }

    #[test]
    fn nostril_peaks_are_filed_under_the_step_and_region_the_tip_was_in() {
        let steps = [
            place(0.0, 0.01, Region::Nasal),
            place(1.0, 0.09, Region::Bend),
            place(2.0, 0.12, Region::Pharynx),
            place(3.0, 0.06, Region::Nasal),
        ];
        let samples = [
            sample(0.5, 1.0, -0.5, 0.2),
            sample(1.0, -3.0, 0.1, 0.3), // at a step's start: that step's
            sample(1.7, f64::NAN, 9.0, 9.0), // skipped: not finite
            sample(2.5, 2.0, 0.2, -2.5),
            sample(3.5, 1.5, 0.7, 0.1),
        ];
        let p = NostrilPeaks::of(&samples, &steps).unwrap();
        assert_eq!(p.overall[0].peak_n, 3.0);
        assert_eq!(
            (
                p.overall[0].time_s,
                p.overall[0].tip_progress_m,
                p.overall[0].region
            ),
            (1.0, 0.09, Region::Bend)
        );
        assert_eq!(
            (p.overall[1].peak_n, p.overall[1].region),
            (0.7, Region::Nasal)
        );
        assert_eq!(p.overall[1].time_s, 3.5);
        assert_eq!(
            (p.overall[2].peak_n, p.overall[2].region),
            (2.5, Region::Pharynx)
        );
        // Regions in the order first reached; the nasal passage twice (in, then out).
        let regions: Vec<Region> = p.by_region.iter().map(|r| r.region).collect();
        assert_eq!(regions, [Region::Nasal, Region::Bend, Region::Pharynx]);
        assert_eq!(p.by_region[0].peak_n, [1.5, 0.7, 0.2]);
        assert_eq!(p.by_region[1].peak_n, [3.0, 0.1, 0.3]);
        assert_eq!(p.by_region[2].peak_n, [2.0, 0.2, 2.5]);
        // One second at each step; the last lasts to the last sample, 3.5 s.
        assert_eq!(p.by_region[0].duration_s, 1.5);
        assert_eq!(
            (p.by_region[1].duration_s, p.by_region[2].duration_s),
            (1.0, 1.0)
        );
        // A sample before the first step is the first step's.
        let early = NostrilPeaks::of(&[sample(-0.1, 4.0, 0.0, 0.0)], &steps).unwrap();
        assert_eq!(early.overall[0].region, Region::Nasal);
        assert_eq!(early.by_region[0].peak_n[0], 4.0);
        // Nothing to file, or nowhere to file it.
        assert!(NostrilPeaks::of(&[], &steps).is_none());
        assert!(NostrilPeaks::of(&[sample(0.0, f64::NAN, 0.0, 0.0)], &steps).is_none());
        assert!(NostrilPeaks::of(&samples, &[]).is_none());
    }

    #[test]
    fn an_operators_nostril_peaks_are_its_trials_peaks_and_its_episode_is_unchanged() {
        let cfg = PhantomConfig::default();
        let kind = OperatorKind::Experienced;
        let trials = operator_nostril_peaks(&cfg, kind, 5..7).unwrap();
        assert_eq!(trials.len(), 2);
        for t in &trials {
            // The same episode as the evaluation's bare operator: the recording
            // wrapper only reads.
            let mut op = ScriptedOperator::new(kind, t.seed);
            let options = nti_sim::EpisodeOptions {
                render: false,
                ..Default::default()
            };
            let rec = nti_sim::run_episode(&cfg, t.seed, &mut op, &options).unwrap();
            assert_eq!(t.success, rec.outcome.success);
            assert!(
                t.success,
                "the experienced operator intubates seed {}",
                t.seed
            );
            assert_eq!(t.end, "success");
            let p = t.nostril_peaks.as_ref().unwrap();
            for c in 0..3 {
                let channel = nti_core::Channel::ALL[c];
                let peak = t.metrics.channel(channel).peak_n;
                assert_eq!(peak, rec.outcome.metrics.channel(channel).peak_n);
                // Every sample is filed: the overall peak is the evaluation's peak, and
                // the largest of the regions'.
                assert_eq!(p.overall[c].peak_n, peak);
                let most = p.by_region.iter().map(|r| r.peak_n[c]).fold(0.0, f64::max);
                assert_eq!(most, peak);
            }
            // A success went through the nose, the bend and the pharynx into the trachea,
            // and the time spent adds up to the episode's.
            let regions: Vec<Region> = p.by_region.iter().map(|r| r.region).collect();
            for r in [
                Region::Nasal,
                Region::Bend,
                Region::Pharynx,
                Region::Trachea,
            ] {
                assert!(regions.contains(&r), "{regions:?}");
            }
            let spent: f64 = p.by_region.iter().map(|r| r.duration_s).sum();
            let last = rec.samples.last().unwrap().time_s - rec.steps[0].time_s;
            assert!((spent - last).abs() < 1e-9, "{spent} {last}");
        }
    }

    #[test]
    fn a_diagnosis_keeps_the_deepest_point_the_last_step_and_the_peak_force_step() {
        let snaps = [
            snapshot(0, 0.01, 1.0),
            snapshot(1, 0.09, 3.0),
            snapshot(2, 0.10, 9.0),
            snapshot(3, 0.07, 2.0),
        ];
        let d = TrialDiagnosis::of(&snaps).unwrap();
        assert_eq!(d.deepest_progress_m, 0.10);
        assert_eq!(d.deepest_region, Region::Bend);
        assert_eq!(d.last.step, 3);
        assert_eq!(d.at_peak_ee_force.step, 2);
        assert_eq!(d.progress_m, [0.01, 0.09, 0.10, 0.07]);
        assert_eq!((d.sent.len(), d.expert.len()), (4, 4));
        let mut d = d;
        d.sent = vec![
            [1.0, 2.0, 3.0],
            [10.0, 20.0, 30.0],
            [5.0, 5.0, 5.0],
            [0.5, 0.5, 0.5],
        ];
        // Steps 0 and 3 began shallower than 8 cm, step 1 and 2 deeper.
        assert_eq!(d.sent_below(0.08), [1.5, 2.5, 3.5]);
        assert_eq!(d.sent_below(0.0), [0.0; 3]);
        assert!(TrialDiagnosis::of(&[]).is_none());
    }
}
