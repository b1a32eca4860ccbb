//! Reports of an evaluation: the table beside the paper's Table I (Markdown and CSV),
//! the radar chart, and success per training seed.

use crate::Error;
use nti_forces::{
    plot_radar, read_reference_csv, EvaluationTable, RadarSeries, SafetyThresholds, Trial,
};
use nti_policy::Variant;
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
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(|source| Error::Io {
            path: path.display().to_string(),
            source,
        })
    };
    write("table.md", &md)?;
    write("table.csv", &table.to_csv())?;
    let series: Vec<RadarSeries> = table.rows.iter().map(RadarSeries::from_summary).collect();
    plot_radar(
        &series,
        &SafetyThresholds::default(),
        "nti phantom: operators and policies",
        dir.join("radar.png"),
    )?;
    Ok(md)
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
