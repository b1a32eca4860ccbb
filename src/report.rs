//! Reports of trials and evaluations: the table beside the paper's Table I
//! (Markdown and CSV), the radar chart, success per training seed, a trial's
//! force trace and overlay frames, a training's loss curve.

use crate::perception::Perceived;
use crate::system::TrialLog;
use crate::Error;
use image::RgbImage;
use nti_forces::{
    plot_force_trace, plot_lines, plot_radar, read_reference_csv, EvaluationTable, ForceTrace,
    NamedSeries, RadarSeries, SafetyThresholds, Trial,
};
use nti_policy::{TrainReport, Variant};
use nti_seg::{render_overlay, OverlayStyle};
use std::path::Path;

/// The paper's Table I (testdata/table1.csv).
pub const PAPER_TABLE: &str = include_str!("../testdata/table1.csv");

/// Writes `table.md`, `table.csv` and `radar.png` of `trials` into `dir`; the Markdown
/// starts with a title and `header`. Returns the Markdown.
pub fn evaluation_report(dir: &Path, trials: &[Trial], header: &str) -> Result<String, Error> {
    let table = EvaluationTable::from_trials(trials);
    let paper = read_reference_csv(PAPER_TABLE.as_bytes())?;
    let md = format!(
        "# Evaluation on the nti phantom\n\n{header}\n\n{}",
        table.to_markdown(&paper)
    );
    write_text(dir, "table.md", &md)?;
    write_text(dir, "table.csv", &table.to_csv())?;
    let series: Vec<RadarSeries> = table.rows.iter().map(RadarSeries::from_summary).collect();
    plot_radar(
        &series,
        &SafetyThresholds::default(),
        "nti phantom: operators and policies",
        dir.join("radar.png"),
    )?;
    Ok(md)
}

/// Writes `summary.md` (the table of `trials` beside the paper's rows of
/// `paper_groups`), `table.csv` and, when there is any row, `radar.png`
/// titled `radar_title` (the paper's rows named `GROUP (paper)`) into `dir`.
/// Returns the table and its Markdown.
pub fn table_beside_paper(
    dir: &Path,
    trials: &[Trial],
    paper_groups: &[&str],
    radar_title: &str,
) -> Result<(EvaluationTable, String), Error> {
    let table = EvaluationTable::from_trials(trials);
    let paper = read_reference_csv(PAPER_TABLE.as_bytes())?;
    let paper_rows: Vec<_> = paper
        .into_iter()
        .filter(|r| paper_groups.contains(&r.group.as_str()))
        .collect();
    let markdown = table.to_markdown(&paper_rows);
    write_text(dir, "summary.md", &markdown)?;
    write_text(dir, "table.csv", &table.to_csv())?;
    let mut series: Vec<RadarSeries> = table.rows.iter().map(RadarSeries::from_summary).collect();
    series.extend(paper_rows.iter().map(|r| {
        let mut s = RadarSeries::from_reference(r);
        s.name = format!("{} (paper)", r.group);
        s
    }));
    if !series.is_empty() {
        plot_radar(
            &series,
            &SafetyThresholds::default(),
            radar_title,
            dir.join("radar.png"),
        )?;
    }
    Ok((table, markdown))
}

/// Plots the prosthesis trace of a trial (impulse threshold 1.5 N, the
/// paper's safety thresholds) to `path`, when the trial has one.
pub fn save_trial_trace(log: &TrialLog, title: &str, path: &Path) -> Result<(), Error> {
    if let Ok(trace) = ForceTrace::from_samples(&log.samples) {
        plot_force_trace(&trace, 1.5, &SafetyThresholds::default(), title, path)?;
    }
    Ok(())
}

/// Saves the frame with the tracked tube drawn on it to `path`. Overlays are
/// for people: a failure to draw or save one is ignored, so that it never
/// stops a trial.
pub fn save_overlay(path: &Path, frame: &RgbImage, perceived: &Perceived) {
    if let Ok(img) = render_overlay(
        frame,
        None,
        None,
        perceived.tube.as_ref(),
        &OverlayStyle::default(),
    ) {
        let _ = img.save(path);
    }
}

/// Plots a training's loss per step, and its validation loss where it has any, to
/// `path` (PNG), titled `title`.
pub fn save_loss_curve(report: &TrainReport, title: &str, path: &Path) -> Result<(), Error> {
    let mut series = vec![NamedSeries {
        name: "training loss".into(),
        points: report
            .history
            .iter()
            .map(|r| (r.step as f64, f64::from(r.loss)))
            .collect(),
    }];
    if !report.validation.is_empty() {
        series.push(NamedSeries {
            name: "validation loss".into(),
            points: report
                .validation
                .iter()
                .map(|(s, l)| (*s as f64, f64::from(*l)))
                .collect(),
        });
    }
    Ok(plot_lines(&series, title, "step", "loss", false, path)?)
}

/// Writes `text` to `dir/name`.
fn write_text(dir: &Path, name: &str, text: &str) -> Result<(), Error> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|source| Error::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Success per training seed, then mean ± sample standard deviation of the success
/// rate over the seeds, per variant, as Markdown.
///
/// ```
/// use nti_policy::Variant;
/// let md = nti::report::seed_summary(&[(Variant::Act, 0, 8, 10), (Variant::Act, 1, 6, 10)]);
/// assert!(md.contains("| act | 8/10, 6/10 | 70.0 ± 14.1 % |"));
/// ```
pub fn seed_summary(runs: &[(Variant, u64, usize, usize)]) -> String {
    let mut md =
        String::from("| variant | success per training seed | mean ± std |\n|---|---|---|\n");
    for variant in Variant::ALL {
        let mine: Vec<_> = runs.iter().filter(|r| r.0 == variant).collect();
        if mine.is_empty() {
            continue;
        }
        let rates: Vec<f64> = mine
            .iter()
            .map(|r| 100.0 * r.2 as f64 / r.3.max(1) as f64)
            .collect();
        let mean = rates.iter().sum::<f64>() / rates.len() as f64;
        let std = if rates.len() > 1 {
            (rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (rates.len() - 1) as f64)
                .sqrt()
        } else {
            0.0
        };
        let each: Vec<String> = mine.iter().map(|r| format!("{}/{}", r.2, r.3)).collect();
        md.push_str(&format!(
            "| {variant} | {} | {mean:.1} ± {std:.1} % |\n",
            each.join(", ")
        ));
    }
    md
}
