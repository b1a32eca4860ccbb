//! Evaluation tables in the shape of the paper's Table I: per group of
//! trials, the success rate over all trials, then the time and the
//! per-channel log-impulse and peak over the successful trials only — here
//! with n and standard deviations beside the means (the paper has none).

use crate::{ForceError, TraceMetrics};
use nti_core::Channel;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io::Read;

/// One trial: its group, whether it succeeded, and its force metrics
/// (`metrics.duration_s` is the intubation time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    /// The group it belongs to (an operator group or a policy variant).
    pub group: String,
    /// Whether the intubation succeeded.
    pub success: bool,
    /// Its metrics.
    pub metrics: TraceMetrics,
}

/// Mean, sample standard deviation (n − 1) and count of a set of values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    /// Number of values.
    pub n: usize,
    /// Their mean; `None` when `n == 0`.
    pub mean: Option<f64>,
    /// Their sample standard deviation; `None` when `n < 2`.
    pub std: Option<f64>,
}

impl Stat {
    /// The statistics of `values`.
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self {
                n,
                mean: None,
                std: None,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = (n >= 2).then(|| {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        });
        if mean.is_finite() && std.is_none_or(f64::is_finite) {
            return Self {
                n,
                mean: Some(mean),
                std,
            };
        }
        // The plain sums overflowed (values near f64::MAX): the same statistics on
        // values scaled by their largest magnitude, which cannot overflow in the sums;
        // only a deviation beyond f64::MAX (values of both signs near it) stays infinite.
        let scale = values.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let mean_scaled = values.iter().map(|v| v / scale).sum::<f64>() / n as f64;
        let std_scaled = (n >= 2).then(|| {
            (values
                .iter()
                .map(|v| (v / scale - mean_scaled).powi(2))
                .sum::<f64>()
                / (n - 1) as f64)
                .sqrt()
        });
        Self {
            n,
            mean: Some(mean_scaled * scale),
            std: std_scaled.map(|s| s * scale),
        }
    }

    /// Whether the mean and deviation, where defined, are finite.
    pub fn is_finite(&self) -> bool {
        self.mean.is_none_or(f64::is_finite) && self.std.is_none_or(f64::is_finite)
    }
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupSummary {
    /// The group.
    pub group: String,
    /// Number of trials.
    pub n_trials: usize,
    /// Number of successful trials.
    pub n_success: usize,
    /// `n_success / n_trials`.
    pub success_rate: f64,
    /// Intubation time over successful trials, seconds.
    pub time_s: Stat,
    /// Log-impulse per channel over successful trials, [`Channel::ALL`] order.
    pub log_impulse: [Stat; 5],
    /// Peak per channel over successful trials, newtons.
    pub peak_n: [Stat; 5],
}

/// A Table-I-shaped evaluation: one [`GroupSummary`] per group, in the order
/// the groups first appear among the trials.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationTable {
    /// The rows.
    pub rows: Vec<GroupSummary>,
}

impl EvaluationTable {
    /// Aggregate trials into groups.
    ///
    /// ```
    /// use nti_core::Channel;
    /// use nti_forces::{ChannelMetrics, EvaluationTable, NamedChannelMetrics, TraceMetrics, Trial};
    /// let trial = |group: &str, success, duration_s| Trial {
    ///     group: group.into(),
    ///     success,
    ///     metrics: TraceMetrics {
    ///         duration_s,
    ///         channels: Channel::ALL
    ///             .iter()
    ///             .map(|c| NamedChannelMetrics {
    ///                 name: c.name().into(),
    ///                 metrics: ChannelMetrics { peak_n: 2.0, impulse_ns: 0.5, log_impulse: 0.5f64.ln_1p() },
    ///             })
    ///             .collect(),
    ///     },
    /// };
    /// let table = EvaluationTable::from_trials(&[trial("racct", true, 9.0), trial("racct", false, 20.0)]);
    /// assert_eq!(table.rows[0].success_rate, 0.5);
    /// assert_eq!(table.rows[0].time_s.mean, Some(9.0)); // successful trials only
    /// ```
    pub fn from_trials(trials: &[Trial]) -> Self {
        let mut groups: Vec<&str> = Vec::new();
        for t in trials {
            if !groups.contains(&t.group.as_str()) {
                groups.push(&t.group);
            }
        }
        let rows = groups
            .into_iter()
            .map(|g| {
                let all: Vec<&Trial> = trials.iter().filter(|t| t.group == g).collect();
                let ok: Vec<&Trial> = all.iter().copied().filter(|t| t.success).collect();
                let per = |f: &dyn Fn(&Trial) -> f64| {
                    Stat::of(&ok.iter().map(|t| f(t)).collect::<Vec<_>>())
                };
                GroupSummary {
                    group: g.to_string(),
                    n_trials: all.len(),
                    n_success: ok.len(),
                    success_rate: ok.len() as f64 / all.len() as f64,
                    time_s: per(&|t| t.metrics.duration_s),
                    log_impulse: Channel::ALL.map(|c| per(&|t| t.metrics.channel(c).log_impulse)),
                    peak_n: Channel::ALL.map(|c| per(&|t| t.metrics.channel(c).peak_n)),
                }
            })
            .collect();
        Self { rows }
    }

    /// [`EvaluationTable::from_trials`], with an error instead of an infinite value:
    /// every trial's metrics must be finite ([`TraceMetrics::check_finite`]) and so
    /// must every mean and deviation of the table.
    pub fn try_from_trials(trials: &[Trial]) -> Result<Self, ForceError> {
        for t in trials {
            t.metrics.check_finite()?;
        }
        let table = Self::from_trials(trials);
        table.check_finite()?;
        Ok(table)
    }

    /// Checks that every mean and deviation of the table is finite (an error naming
    /// the group and the column otherwise).
    pub fn check_finite(&self) -> Result<(), ForceError> {
        for row in &self.rows {
            let overflow = |metric| ForceError::Overflow {
                column: row.group.clone(),
                metric,
            };
            if !row.time_s.is_finite() {
                return Err(overflow("time statistics"));
            }
            if !row.log_impulse.iter().all(|s| s.is_finite()) {
                return Err(overflow("log-impulse statistics"));
            }
            if !row.peak_n.iter().all(|s| s.is_finite()) {
                return Err(overflow("peak statistics"));
            }
        }
        Ok(())
    }

    /// The table as CSV in Table I's column order, each mean followed by its
    /// standard deviation (`_std`, empty when undefined), with the counts
    /// after the group name.
    pub fn to_csv(&self) -> String {
        let mut out = String::from("group,n_trials,n_success,success_rate,time_s,time_s_std");
        for c in Channel::ALL {
            let _ = write!(
                out,
                ",ln_impulse_{0},ln_impulse_{0}_std",
                c.name().to_lowercase()
            );
        }
        for c in Channel::ALL {
            let _ = write!(out, ",peak_{0}_n,peak_{0}_n_std", c.name().to_lowercase());
        }
        out.push('\n');
        let opt = |v: Option<f64>| v.map(|x| format!("{x:.4}")).unwrap_or_default();
        for r in &self.rows {
            let _ = write!(
                out,
                "{},{},{},{:.4}",
                r.group, r.n_trials, r.n_success, r.success_rate
            );
            for s in std::iter::once(&r.time_s)
                .chain(&r.log_impulse)
                .chain(&r.peak_n)
            {
                let _ = write!(out, ",{},{}", opt(s.mean), opt(s.std));
            }
            out.push('\n');
        }
        out
    }

    /// The table as Markdown, `mean ± std` per cell, with n beside the
    /// success rate; `reference` rows (for example the paper's Table I) are
    /// appended, marked "(paper)".
    pub fn to_markdown(&self, reference: &[ReferenceRow]) -> String {
        let mut out = String::from("| group | n | success | time (s) |");
        for c in Channel::ALL {
            let _ = write!(out, " ln I {c} |");
        }
        for c in Channel::ALL {
            let _ = write!(out, " peak {c} (N) |");
        }
        out.push_str("\n|---|---:|---:|---:|");
        out.push_str(&"---:|".repeat(10));
        out.push('\n');
        let cell = |s: &Stat| match (s.mean, s.std) {
            (Some(m), Some(sd)) => format!("{m:.2} ± {sd:.2}"),
            (Some(m), None) => format!("{m:.2}"),
            _ => "—".to_string(),
        };
        for r in &self.rows {
            let _ = write!(
                out,
                "| {} | {} | {:.0} % ({}/{}) | {} |",
                r.group,
                r.n_trials,
                100.0 * r.success_rate,
                r.n_success,
                r.n_trials,
                cell(&r.time_s)
            );
            for s in r.log_impulse.iter().chain(&r.peak_n) {
                let _ = write!(out, " {} |", cell(s));
            }
            out.push('\n');
        }
        for p in reference {
            let _ = write!(
                out,
                "| {} (paper) | 20 | {:.0} % | {:.2} |",
                p.group,
                100.0 * p.success_rate,
                p.time_s
            );
            for v in p.ln_impulse.iter().chain(&p.peak_n) {
                let _ = write!(out, " {v:.2} |");
            }
            out.push('\n');
        }
        out
    }

    /// The row of a group.
    pub fn row(&self, group: &str) -> Option<&GroupSummary> {
        self.rows.iter().find(|r| r.group == group)
    }
}

/// One row of a Table-I-shaped CSV (the paper's, or one of ours): means only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceRow {
    /// The group.
    pub group: String,
    /// Success rate, 0..1.
    pub success_rate: f64,
    /// Mean time of successful trials, seconds.
    pub time_s: f64,
    /// Mean log-impulse per channel, [`Channel::ALL`] order.
    pub ln_impulse: [f64; 5],
    /// Mean peak per channel, newtons.
    pub peak_n: [f64; 5],
}

/// Read a Table-I-shaped CSV: columns found by name (`group`,
/// `success_rate`, `time_s`, `ln_impulse_fx`.., `peak_fx_n`..), other
/// columns ignored, so both the paper's `table1.csv` and
/// [`EvaluationTable::to_csv`] output can be read. Empty cells read as NaN.
pub fn read_reference_csv(reader: impl Read) -> Result<Vec<ReferenceRow>, ForceError> {
    let (mut rdr, header) = crate::trace::csv_with_header(reader)?;
    let header: Vec<String> = header.iter().map(|h| h.to_ascii_lowercase()).collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| ForceError::Csv {
                line: 1,
                message: format!("missing column '{name}'"),
            })
    };
    let group = col("group")?;
    let success = col("success_rate")?;
    let time = col("time_s")?;
    let mut ln_idx = [0; 5];
    let mut peak_idx = [0; 5];
    for c in Channel::ALL {
        ln_idx[c.index()] = col(&format!("ln_impulse_{}", c.name().to_lowercase()))?;
        peak_idx[c.index()] = col(&format!("peak_{}_n", c.name().to_lowercase()))?;
    }
    let mut rows = Vec::new();
    for (i, rec) in rdr.records().enumerate() {
        let line = i + 2;
        let rec = rec.map_err(|e| ForceError::Csv {
            line,
            message: e.to_string(),
        })?;
        let num = |j: usize| -> Result<f64, ForceError> {
            let s = rec.get(j).unwrap_or("");
            if s.is_empty() {
                return Ok(f64::NAN);
            }
            s.parse().map_err(|_| ForceError::Csv {
                line,
                message: format!("column '{}': '{s}' is not a number", header[j]),
            })
        };
        let mut row = ReferenceRow {
            group: rec.get(group).unwrap_or("").to_string(),
            success_rate: num(success)?,
            time_s: num(time)?,
            ln_impulse: [0.0; 5],
            peak_n: [0.0; 5],
        };
        for k in 0..5 {
            row.ln_impulse[k] = num(ln_idx[k])?;
            row.peak_n[k] = num(peak_idx[k])?;
        }
        rows.push(row);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ChannelMetrics, NamedChannelMetrics};

    fn trial(group: &str, success: bool, time: f64, peaks: [f64; 5], lns: [f64; 5]) -> Trial {
        Trial {
            group: group.into(),
            success,
            metrics: TraceMetrics {
                duration_s: time,
                channels: Channel::ALL
                    .iter()
                    .map(|c| NamedChannelMetrics {
                        name: c.name().into(),
                        metrics: ChannelMetrics {
                            peak_n: peaks[c.index()],
                            impulse_ns: lns[c.index()].exp_m1(),
                            log_impulse: lns[c.index()],
                        },
                    })
                    .collect(),
            },
        }
    }

    #[test]
    fn table_equals_hand_computed_values() {
        let trials = vec![
            trial(
                "a",
                true,
                8.0,
                [2.0, 1.0, 0.5, 0.2, 1.0],
                [0.3, 0.0, 0.0, 0.0, 0.1],
            ),
            trial("b", true, 5.0, [1.0; 5], [0.0; 5]),
            trial(
                "a",
                true,
                10.0,
                [3.0, 1.0, 0.5, 0.4, 2.0],
                [0.5, 0.0, 0.0, 0.0, 0.3],
            ),
            trial("a", false, 20.0, [9.0; 5], [3.0; 5]),
            trial(
                "a",
                true,
                12.0,
                [1.0, 1.0, 0.5, 0.6, 3.0],
                [0.1, 0.0, 0.0, 0.0, 0.2],
            ),
        ];
        let t = EvaluationTable::from_trials(&trials);
        assert_eq!(t.rows.len(), 2);
        let a = &t.rows[0];
        assert_eq!(a.group, "a");
        assert_eq!((a.n_trials, a.n_success), (4, 3));
        assert_eq!(a.success_rate, 0.75);
        // time over successes: 8, 10, 12 -> mean 10, sample std 2.
        assert_eq!(a.time_s.mean, Some(10.0));
        assert_eq!(a.time_s.std, Some(2.0));
        // peak Fx: 2, 3, 1 -> mean 2, std 1; F2: 1, 2, 3 -> 2, 1.
        assert_eq!(a.peak_n[0].mean, Some(2.0));
        assert_eq!(a.peak_n[0].std, Some(1.0));
        assert_eq!(a.peak_n[4].mean, Some(2.0));
        // ln I Fx: 0.3, 0.5, 0.1 -> mean 0.3, std 0.2.
        assert!((a.log_impulse[0].mean.unwrap() - 0.3).abs() < 1e-12);
        assert!((a.log_impulse[0].std.unwrap() - 0.2).abs() < 1e-12);
        let b = &t.rows[1];
        assert_eq!(b.success_rate, 1.0);
        assert_eq!(b.time_s.std, None); // n = 1
    }

    #[test]
    fn group_without_success_has_no_means() {
        let t = EvaluationTable::from_trials(&[trial("x", false, 20.0, [1.0; 5], [0.0; 5])]);
        assert_eq!(t.rows[0].success_rate, 0.0);
        assert_eq!(
            t.rows[0].time_s,
            Stat {
                n: 0,
                mean: None,
                std: None
            }
        );
        assert!(t.to_markdown(&[]).contains("—"));
    }

    #[test]
    fn csv_round_trips_through_the_reference_reader() {
        let trials = vec![
            trial(
                "racct",
                true,
                9.0,
                [1.5, 1.4, 1.3, 1.0, 1.8],
                [0.1, 0.0, 0.0, 0.0, 0.3],
            ),
            trial(
                "racct",
                true,
                10.0,
                [1.7, 1.6, 1.3, 1.2, 1.8],
                [0.2, 0.0, 0.0, 0.0, 0.3],
            ),
        ];
        let t = EvaluationTable::from_trials(&trials);
        let rows = read_reference_csv(t.to_csv().as_bytes()).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].group, "racct");
        assert_eq!(rows[0].time_s, 9.5);
        assert!((rows[0].peak_n[0] - 1.6).abs() < 1e-9);
    }

    #[test]
    fn reads_the_papers_table_one() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../testdata/table1.csv");
        let rows = read_reference_csv(std::fs::File::open(path).unwrap()).unwrap();
        assert_eq!(rows.len(), 9);
        let racct = rows.iter().find(|r| r.group == "racct").unwrap();
        assert_eq!(racct.success_rate, 1.0);
        assert_eq!(racct.time_s, 9.13);
        assert_eq!(racct.peak_n[4], 1.81);
        let md = EvaluationTable { rows: vec![] }.to_markdown(&rows);
        assert!(md.contains("| racct (paper) | 20 | 100 % | 9.13 |"));
    }

    #[test]
    fn reference_reader_names_missing_columns_and_bad_numbers() {
        let e = read_reference_csv("group,success_rate\nx,1\n".as_bytes()).unwrap_err();
        assert!(e.to_string().contains("time_s"), "{e}");
        let mut csv = String::from("group,success_rate,time_s");
        for c in ["fx", "fy", "fz", "f1", "f2"] {
            csv += &format!(",ln_impulse_{c}");
        }
        for c in ["fx", "fy", "fz", "f1", "f2"] {
            csv += &format!(",peak_{c}_n");
        }
        csv += "\nx,abc,1,0,0,0,0,0,1,1,1,1,1\n";
        let e = read_reference_csv(csv.as_bytes()).unwrap_err();
        assert!(matches!(e, ForceError::Csv { line: 2, .. }), "{e}");
    }
}
