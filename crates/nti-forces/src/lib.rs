//! Everything about contact force in robotic intubation: validated force
//! traces, the paper's metrics (peak, impulse above 1.5 N, log-impulse,
//! time), the safety thresholds and the 70 % training filter, Table-I-style
//! evaluation tables, the radar chart and force-trace plots, force sources,
//! and a real-time [`SafetyMonitor`].
//!
//! Units: seconds and newtons; impulse in newton-seconds.
//!
//! ```
//! use nti_core::Channel;
//! use nti_forces::{assess, ForceTrace, MetricsConfig, SafetyThresholds};
//!
//! // A 7 s trial where Fx ramps to 2 N over 3 s, holds it for 1 s, ramps down.
//! let csv = "t,Fx,Fy,Fz,F1,F2\n0,0,0,0,0,0\n3,2,0,0,0,0\n4,2,0,0,0,0\n7,0,0,0,0,0\n";
//! let trace = ForceTrace::from_csv_reader(csv.as_bytes())?;
//! let metrics = trace.metrics(&MetricsConfig::default());
//! let fx = metrics.channel(Channel::Fx);
//! assert_eq!(fx.peak_n, 2.0);
//! // 0.5 N above threshold for 1 s, plus the two ramps' tips above 1.5 N.
//! assert!((fx.impulse_ns - (0.5 + 2.0 * 0.5 * 0.5 * 0.75)).abs() < 1e-12);
//! let verdict = assess(&metrics, &SafetyThresholds::default());
//! assert!(verdict.passes_safety && verdict.passes_filter);
//! # Ok::<(), nti_forces::ForceError>(())
//! ```

pub mod eval;
pub mod metrics;
pub mod monitor;
pub mod plot;
pub mod safety;
pub mod source;
pub mod trace;

pub use eval::{read_reference_csv, EvaluationTable, GroupSummary, ReferenceRow, Stat, Trial};
pub use metrics::{
    impulse_above_threshold_ns, peak_abs_n, ChannelMetrics, LogImpulse, MetricsConfig,
    NamedChannelMetrics, TraceMetrics,
};
pub use monitor::{MonitorConfig, Reason, SafetyMonitor, Verdict};
pub use plot::{plot_force_trace, plot_lines, plot_radar, NamedSeries, RadarSeries};
pub use safety::{assess, Assessment, Rule, RuleFailure, SafetyThresholds};
pub use source::{ForceSource, LineForceSource, LineProtocol, ReplaySource};
pub use trace::ForceTrace;

use nti_core::{Channel, ProsthesisSample, Stamped};

/// Errors of nti-forces. Row numbers are 0-based sample indices; CSV line
/// numbers count the header as line 1.
#[derive(Debug, thiserror::Error)]
pub enum ForceError {
    /// A trace needs at least one sample.
    #[error("the trace has no samples")]
    EmptyTrace,
    /// One of the five prosthesis channels is missing.
    #[error("channel {channel} is missing (a trace needs Fx, Fy, Fz, F1 and F2)")]
    MissingChannel {
        /// The missing channel.
        channel: Channel,
    },
    /// Two columns have the same name.
    #[error("column '{column}' appears twice")]
    DuplicateColumn {
        /// The repeated name.
        column: String,
    },
    /// A column's length differs from the time column's.
    #[error("column '{column}' has {len} values but there are {expected} time stamps")]
    RaggedColumn {
        /// The column.
        column: String,
        /// Its length.
        len: usize,
        /// The number of time stamps.
        expected: usize,
    },
    /// A value is NaN or infinite.
    #[error("row {row}, column '{column}': value {value} is not finite")]
    NonFinite {
        /// The sample index.
        row: usize,
        /// The column (`t` for the time).
        column: String,
        /// The value.
        value: f64,
    },
    /// Time stamps must increase strictly.
    #[error(
        "row {row}: time {time_s} s does not follow {previous_s} s (times must increase strictly)"
    )]
    TimeNotIncreasing {
        /// The sample index.
        row: usize,
        /// The previous time stamp, seconds.
        previous_s: f64,
        /// This time stamp, seconds.
        time_s: f64,
    },
    /// A CSV file is malformed.
    #[error("line {line}: {message}")]
    Csv {
        /// The line (1 = header).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A force monitor sent a line that does not follow its protocol.
    #[error("force monitor protocol: {0}")]
    Protocol(String),
    /// A force source could not deliver a sample.
    #[error("force source: {0}")]
    Source(String),
    /// A metric of a trace (or an aggregate of metrics) is too large for an f64: an
    /// error rather than an infinite value (which JSON would write as `null`).
    #[error("{metric} of '{column}' overflows (input values too large to measure)")]
    Overflow {
        /// The column (`t` for the time, or a group name for aggregates).
        column: String,
        /// The metric (`impulse`, `duration`, ...).
        metric: &'static str,
    },
    /// A picture could not be drawn or written.
    #[error("plot: {0}")]
    Plot(String),
    /// A setting is not finite or lies outside its stated range.
    #[error("{field} = {value} is not in {range} (finite values only)")]
    Setting {
        /// The setting's name (a dotted path for nested configurations).
        field: String,
        /// Its value.
        value: f64,
        /// The range it must lie in, with its unit.
        range: &'static str,
    },
}

impl ForceError {
    /// Turn a row-indexed validation error into a CSV line error (the first
    /// data row is line 2).
    fn at_csv_line(self) -> Self {
        match self {
            ForceError::NonFinite { row, column, value } => ForceError::Csv {
                line: row + 2,
                message: format!("column '{column}': value {value} is not finite"),
            },
            ForceError::TimeNotIncreasing {
                row,
                previous_s,
                time_s,
            } => ForceError::Csv {
                line: row + 2,
                message: format!(
                    "time {time_s} s does not follow {previous_s} s (times must increase strictly)"
                ),
            },
            other => other,
        }
    }
}

/// Metrics and assessment of a recorded episode in one call: the trace of
/// `samples`, its metrics under `config`, and its verdict under `thresholds`.
pub fn assess_samples(
    samples: &[Stamped<ProsthesisSample>],
    config: &MetricsConfig,
    thresholds: &SafetyThresholds,
) -> Result<(TraceMetrics, Assessment), ForceError> {
    let metrics = ForceTrace::from_samples(samples)?.metrics(config);
    let assessment = assess(&metrics, thresholds);
    Ok((metrics, assessment))
}
