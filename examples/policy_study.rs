//! One run of the policy study: demonstrations (cached per count and DART noise), the
//! force filter, training with the recipe given by the flags, then closed-loop trials on
//! the validation seeds for each run-time ensemble asked for. Appends one JSON line per
//! ensemble to `OUT/study.jsonl`, so runs compare side by side.
//!
//! `cargo run --release --example policy_study -- --tag NAME [--variant racct]
//! [--demos 40] [--dart 0.3] [--steps 2000] [--loss paper|detached] [--cosine]
//! [--warmup 100] [--no-vae] [--window 3] [--ensembles newest:0.3,oldest:0.95]
//! [--trials 10] [--test] [--takeover-rounds 3 --takeover-rollouts 40
//! --takeover-rule 5,2.5,150]`
//!
//! With `--takeover-rounds K` the first training is followed by K expert-takeover rounds
//! (`nti::experiment::train_with_takeovers`), each scored as `<tag>-r<k>`.
//!
//! Choices are made on the validation seeds; `--test` runs the test seeds instead (once,
//! for the final table).

use clap::Parser;
use nti::experiment::{
    collect_demonstrations, finished_steps, fresh_dataset, oracle_training_episodes,
    run_oracle_trials, run_trials, train_with_takeovers, SeedSet, TakeoverPlan, TakeoverReport,
    TakeoverRule, ORACLE_EXTRA_STATE,
};
use nti::perception::{Perception, PerceptionConfig};
use nti::system::{training_episodes, trial_metrics, TrialConfig};
use nti_data::{filter_dataset, Dataset, ForceFilterConfig};
use nti_policy::{
    ChunkingPolicy, EnsembleConfig, IndexOrder, LossForm, LrSchedule, PolicyConfig, TrainConfig,
    Trainer, Variant, Weighting,
};
use nti_sim::{CameraConfig, OperatorKind, PhantomConfig};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Train one recipe and score it in closed loop on the validation seeds")]
struct Args {
    #[arg(long, default_value = "target/nti-study")]
    out: PathBuf,
    /// Name of this run in study.jsonl.
    #[arg(long)]
    tag: String,
    #[arg(long, default_value = "racct")]
    variant: Variant,
    #[arg(long, default_value_t = 40)]
    demos: usize,
    /// DART noise while demonstrating, as a fraction of the increment limits (0: none).
    #[arg(long, default_value_t = 0.0)]
    dart: f64,
    #[arg(long, default_value_t = 0.7)]
    filter_fraction: f64,
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    #[arg(long, default_value_t = 8)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// paper (Eq. 2 as written) or detached (L1 on actions, Eq. 2 on the confidence only).
    #[arg(long, default_value = "paper")]
    loss: String,
    #[arg(long)]
    cosine: bool,
    #[arg(long, default_value_t = 0)]
    warmup: usize,
    /// Train without the CVAE (z = 0 in training as at run time).
    #[arg(long)]
    no_vae: bool,
    /// Recurrent window (recurrent variants).
    #[arg(long)]
    window: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run-time ensembles to score, `order:decay` (order oldest or newest).
    #[arg(long, default_value = "newest:0.3")]
    ensembles: String,
    #[arg(long, default_value_t = 10)]
    trials: usize,
    /// Score on the test seeds instead of the validation seeds.
    #[arg(long)]
    test: bool,
    /// Also score every periodic checkpoint of the training (first ensemble only), to
    /// choose the checkpoint by closed-loop success.
    #[arg(long)]
    score_checkpoints: bool,
    /// Diagnostic: train and run an oracle that also sees the five prosthesis channels
    /// (privileged information; never shipped).
    #[arg(long)]
    oracle: bool,
    /// Score this checkpoint instead of training one (the recipe flags are then ignored,
    /// except by the takeover rounds, which train with them).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Expert-takeover (DAgger) rounds after the first training: each runs the latest
    /// policy on fresh demonstration-set phantoms, lets the experienced operator finish
    /// from wherever it hands over, adds those recoveries to the training data, retrains
    /// from scratch and scores the result (tag `<tag>-r<k>`).
    #[arg(long, default_value_t = 0)]
    takeover_rounds: usize,
    /// Rollouts per takeover round.
    #[arg(long, default_value_t = 40)]
    takeover_rollouts: usize,
    /// Takeover rule: end-effector force level, prosthesis level (newtons) and the
    /// latest random hand-over step (see nti::experiment::TakeoverRule).
    #[arg(long, value_delimiter = ',', default_value = "5,2.5,150")]
    takeover_rule: Vec<f64>,
}

fn ensemble(spec: &str, variant: Variant) -> Result<EnsembleConfig, String> {
    let (order, decay) = spec
        .split_once(':')
        .ok_or(format!("ensemble `{spec}`: expected order:decay"))?;
    let order = match order {
        "oldest" => IndexOrder::OldestFirst,
        "newest" => IndexOrder::NewestFirst,
        o => return Err(format!("ensemble order `{o}`: expected oldest or newest")),
    };
    let decay: f64 = decay
        .parse()
        .map_err(|e| format!("ensemble decay `{decay}`: {e}"))?;
    let weighting = if variant.has_confidence_head() {
        Weighting::Confidence
    } else {
        Weighting::Exponential
    };
    Ok(EnsembleConfig {
        decay,
        order,
        weighting,
    })
}

fn run(a: Args) -> Result<(), String> {
    let started = Instant::now();
    let (phantom, camera) = (PhantomConfig::default(), CameraConfig::default());
    let data_dir = a.out.join(format!("demos-{}-dart{}", a.demos, a.dart));
    if !data_dir.join("info.json").exists()
        || Dataset::open(&data_dir).map_err(|e| e.to_string())?.len() != a.demos
    {
        let mut w = fresh_dataset(&data_dir, &phantom, &camera, "policy_study")
            .map_err(|e| e.to_string())?;
        collect_demonstrations(
            &mut w,
            &phantom,
            &camera,
            OperatorKind::Experienced,
            SeedSet::Demonstration.seeds(a.demos),
            a.dart,
        )
        .map_err(|e| e.to_string())?;
    }
    let dataset = Dataset::open(&data_dir).map_err(|e| e.to_string())?;
    let mut filter = ForceFilterConfig::default();
    filter.thresholds.filter_fraction = a.filter_fraction;
    let kept = filter_dataset(&dataset, &filter).kept_positions();
    let mut cfg = PolicyConfig::small(a.variant);
    cfg.use_vae = !a.no_vae;
    if a.oracle {
        cfg.state_dim += ORACLE_EXTRA_STATE;
    }
    cfg.loss.form = match a.loss.as_str() {
        "paper" => LossForm::Paper,
        "detached" => LossForm::DetachedConfidence,
        l => return Err(format!("--loss {l}: expected paper or detached")),
    };
    if let Some(w) = a.window.filter(|_| cfg.recurrent_decoder) {
        cfg.recurrent_window = w;
    }
    let perception = Perception::new(PerceptionConfig {
        image_width: cfg.image_width,
        image_height: cfg.image_height,
        ..Default::default()
    });
    if let Some(dir) = &a.checkpoint {
        let mut policy = nti_policy::ChunkingPolicy::load(dir).map_err(|e| e.to_string())?;
        if a.takeover_rounds > 0 {
            return Err("--takeover-rounds trains its own first policy: drop --checkpoint".into());
        }
        return score(
            &a,
            &a.tag,
            &mut policy,
            &perception,
            kept.len(),
            json!(null),
            cfg.recurrent_window,
            &a.ensembles,
            started,
        );
    }
    let episodes = if a.oracle {
        oracle_training_episodes(&dataset, &kept, &perception)
    } else {
        training_episodes(&dataset, &kept, &perception)
    }
    .map_err(|e| e.to_string())?;
    eprintln!(
        "[{:4.0} s] {} of {} demonstrations kept",
        started.elapsed().as_secs_f64(),
        kept.len(),
        a.demos
    );
    let train = train_config(&a);
    let ckpt = a.out.join("models").join(&a.tag);
    if a.takeover_rounds > 0 && finished_steps(&ckpt) == Some(a.steps) {
        // A stopped run resumes at its rounds: the first training was scored already.
        eprintln!(
            "{}: first training finished before; resuming the rounds",
            ckpt.display()
        );
    } else {
        first_training(
            &a,
            &cfg,
            &train,
            &ckpt,
            episodes.clone(),
            &perception,
            kept.len(),
            started,
        )?;
    }
    if a.takeover_rounds > 0 {
        rounds(
            &a,
            episodes,
            kept.len(),
            &cfg,
            &perception,
            &filter,
            started,
        )?;
    }
    Ok(())
}

/// The first training of a run and its scoring (every periodic checkpoint too with
/// `--score-checkpoints`).
#[allow(clippy::too_many_arguments)]
fn first_training(
    a: &Args,
    cfg: &PolicyConfig,
    train: &TrainConfig,
    ckpt: &std::path::Path,
    episodes: Vec<nti_policy::TrainingEpisode>,
    perception: &Perception,
    kept: usize,
    started: Instant,
) -> Result<(), String> {
    let mut trainer = Trainer::new(cfg, train, episodes).map_err(|e| e.to_string())?;
    let report = trainer.run(Some(ckpt)).map_err(|e| e.to_string())?;
    let val_loss = report.validation.last().map(|v| v.1);
    eprintln!(
        "[{:4.0} s] trained {} steps, validation loss {val_loss:?}",
        started.elapsed().as_secs_f64(),
        a.steps
    );
    let diagnostics = trainer.chunk_diagnostics().map_err(|e| e.to_string())?;
    let mut policy = trainer.into_policy().map_err(|e| e.to_string())?;
    if a.score_checkpoints {
        let mut steps: Vec<PathBuf> = std::fs::read_dir(ckpt.join("checkpoints"))
            .map_err(|e| e.to_string())?
            .flatten()
            .map(|e| e.path())
            .collect();
        steps.sort();
        let first = a.ensembles.split(',').next().unwrap_or("newest:0.3");
        for dir in steps {
            let mut p = nti_policy::ChunkingPolicy::load(&dir).map_err(|e| e.to_string())?;
            let step = json!({ "checkpoint_step": dir.file_name().map(|n| n.to_string_lossy().to_string()) });
            score(
                a,
                &a.tag,
                &mut p,
                perception,
                kept,
                step,
                cfg.recurrent_window,
                first,
                started,
            )?;
        }
    }
    let fit = json!({ "val_loss": val_loss, "chunk": diagnostics });
    score(
        a,
        &a.tag,
        &mut policy,
        perception,
        kept,
        fit,
        cfg.recurrent_window,
        &a.ensembles,
        started,
    )?;
    Ok(())
}

/// The expert-takeover rounds after the first training (kept in `models/<tag>`): each
/// collects the latest policy's recoveries, retrains on the demonstrations plus every
/// round's recoveries so far, and is scored as `<tag>-r<k>`.
fn rounds(
    a: &Args,
    episodes: Vec<nti_policy::TrainingEpisode>,
    kept: usize,
    cfg: &PolicyConfig,
    perception: &Perception,
    filter: &ForceFilterConfig,
    started: Instant,
) -> Result<(), String> {
    let [ee_force_n, prosthesis_n, latest] = a.takeover_rule[..] else {
        return Err("--takeover-rule: expected EE_N,PROSTHESIS_N,LATEST_STEP".into());
    };
    let plan = TakeoverPlan {
        rounds: a.takeover_rounds,
        rollouts: a.takeover_rollouts,
        rule: TakeoverRule {
            ee_force_n,
            prosthesis_n,
            latest_step: latest as usize,
        },
    };
    let base = a.out.join("models").join(&a.tag);
    let mut on_round = |k: usize, report: &TakeoverReport, policy: &mut ChunkingPolicy| {
        eprintln!(
            "[{:4.0} s] round {k}: {report:?}",
            started.elapsed().as_secs_f64()
        );
        let fit = json!({ "takeover": report });
        let tag = format!("{}-r{k}", a.tag);
        // Scoring switches the ensemble; the next round's rollouts run with the
        // configured one.
        let configured = policy.config().ensemble;
        score(
            a,
            &tag,
            policy,
            perception,
            kept,
            fit,
            cfg.recurrent_window,
            &a.ensembles,
            started,
        )
        .map_err(nti::Error::Config)?;
        policy.set_ensemble(configured).map_err(nti::Error::from)
    };
    train_with_takeovers(
        cfg,
        &train_config(a),
        episodes,
        Some(&plan),
        perception,
        filter,
        &base,
        &mut on_round,
    )
    .map_err(|e| e.to_string())?;
    Ok(())
}

fn train_config(a: &Args) -> TrainConfig {
    TrainConfig {
        steps: a.steps,
        batch_size: a.batch,
        lr: a.lr,
        lr_backbone: a.lr,
        seed: a.seed,
        progress: false,
        warmup_steps: a.warmup,
        schedule: if a.cosine {
            LrSchedule::Cosine
        } else {
            LrSchedule::Constant
        },
        ..TrainConfig::small()
    }
}

/// Closed-loop trials for each ensemble of `ensembles`, one line each in study.jsonl.
#[allow(clippy::too_many_arguments)]
fn score(
    a: &Args,
    tag: &str,
    policy: &mut nti_policy::ChunkingPolicy,
    perception: &Perception,
    kept: usize,
    fit: serde_json::Value,
    window: usize,
    ensembles: &str,
    started: Instant,
) -> Result<(), String> {
    let (phantom, camera) = (PhantomConfig::default(), CameraConfig::default());
    let set = if a.test {
        SeedSet::Test
    } else {
        SeedSet::Validation
    };
    let mut out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(a.out.join("study.jsonl"))
        .map_err(|e| e.to_string())?;
    for spec in ensembles.split(',') {
        policy
            .set_ensemble(ensemble(spec, a.variant)?)
            .map_err(|e| e.to_string())?;
        let run = if a.oracle {
            run_oracle_trials
        } else {
            run_trials
        };
        let logs = run(
            policy,
            perception,
            &phantom,
            &camera,
            set.seeds(a.trials),
            &TrialConfig::default(),
        )
        .map_err(|e| e.to_string())?;
        let ok = logs.iter().filter(|(_, l)| l.end.is_success()).count();
        let peaks: Vec<serde_json::Value> = logs
            .iter()
            .filter(|(_, l)| l.end.is_success())
            .filter_map(|(_, l)| trial_metrics(l))
            .map(|m| json!(m.per_channel(|c| c.peak_n)))
            .collect();
        let ends: Vec<String> = logs
            .iter()
            .map(|(s, l)| format!("{s}: {}", l.end))
            .collect();
        let line = json!({
            "tag": tag, "variant": a.variant.to_string(), "set": set.name(), "ensemble": spec, "success": ok, "trials": logs.len(),
            "demos": a.demos, "kept": kept, "dart": a.dart, "steps": a.steps, "batch": a.batch, "lr": a.lr, "loss": a.loss,
            "cosine": a.cosine, "warmup": a.warmup, "vae": !a.no_vae, "oracle": a.oracle, "window": window, "checkpoint": a.checkpoint, "seed": a.seed,
            "fit": fit, "peaks_of_successes": peaks, "ends": ends, "elapsed_s": started.elapsed().as_secs_f64(),
        });
        writeln!(out, "{line}").map_err(|e| e.to_string())?;
        println!(
            "{} {spec}: {ok}/{} on {} seeds [{:.0} s]",
            tag,
            logs.len(),
            set.name(),
            started.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("policy_study: {e}");
            ExitCode::FAILURE
        }
    }
}
