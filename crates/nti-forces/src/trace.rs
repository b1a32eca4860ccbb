//! A validated force trace: strictly increasing time stamps and finite
//! forces on the five prosthesis channels (plus any extra named channels).

use crate::ForceError;
use ndarray::Array2;
use nti_core::{Channel, ProsthesisSample, Stamped};
use std::io::Read;
use std::path::Path;

/// A force trace: sample times in seconds and one column of forces in
/// newtons per channel.
///
/// Invariants (checked by every constructor):
/// - at least one sample;
/// - times finite and strictly increasing;
/// - every value finite;
/// - the five prosthesis channels present (names as in [`Channel::name`],
///   matched ignoring ASCII case), stored first in [`Channel::ALL`] order,
///   followed by any extra channels in the order given;
/// - no duplicate column names, every column as long as the time column.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceTrace {
    times_s: Vec<f64>,
    names: Vec<String>,
    columns: Vec<Vec<f64>>,
}

impl ForceTrace {
    /// A trace from a time column and named force columns. Row numbers in
    /// errors are 0-based sample indices.
    ///
    /// ```
    /// use nti_forces::ForceTrace;
    /// let t = vec![0.0, 0.1, 0.2];
    /// let cols = ["Fx", "Fy", "Fz", "F1", "F2", "tip"]
    ///     .iter()
    ///     .map(|n| (n.to_string(), vec![0.0, 1.0, 0.5]))
    ///     .collect();
    /// let trace = ForceTrace::new(t, cols).unwrap();
    /// assert_eq!(trace.len(), 3);
    /// assert_eq!(trace.channel_names().last().unwrap(), "tip");
    /// ```
    pub fn new(times_s: Vec<f64>, columns: Vec<(String, Vec<f64>)>) -> Result<Self, ForceError> {
        if times_s.is_empty() {
            return Err(ForceError::EmptyTrace);
        }
        for (i, name) in columns.iter().map(|(n, _)| n).enumerate() {
            if columns[..i]
                .iter()
                .any(|(other, _)| other.eq_ignore_ascii_case(name))
            {
                return Err(ForceError::DuplicateColumn {
                    column: name.clone(),
                });
            }
        }
        for (name, col) in &columns {
            if col.len() != times_s.len() {
                return Err(ForceError::RaggedColumn {
                    column: name.clone(),
                    len: col.len(),
                    expected: times_s.len(),
                });
            }
        }
        validate_times(&times_s)?;
        for (name, col) in &columns {
            if let Some(row) = col.iter().position(|v| !v.is_finite()) {
                return Err(ForceError::NonFinite {
                    row,
                    column: name.clone(),
                    value: col[row],
                });
            }
        }
        // Reorder: the five standard channels first, then the extras.
        let mut columns: Vec<Option<(String, Vec<f64>)>> = columns.into_iter().map(Some).collect();
        let mut names = Vec::with_capacity(columns.len());
        let mut ordered = Vec::with_capacity(columns.len());
        for ch in Channel::ALL {
            let slot = columns
                .iter_mut()
                .find(|c| {
                    c.as_ref()
                        .is_some_and(|(n, _)| n.eq_ignore_ascii_case(ch.name()))
                })
                .ok_or(ForceError::MissingChannel { channel: ch })?;
            if let Some((_, col)) = slot.take() {
                names.push(ch.name().to_string());
                ordered.push(col);
            }
        }
        for (name, col) in columns.into_iter().flatten() {
            names.push(name);
            ordered.push(col);
        }
        Ok(Self {
            times_s,
            names,
            columns: ordered,
        })
    }

    /// A trace from stamped prosthesis samples (the five channels only).
    pub fn from_samples(samples: &[Stamped<ProsthesisSample>]) -> Result<Self, ForceError> {
        let times = samples.iter().map(|s| s.time_s).collect();
        let columns = Channel::ALL
            .iter()
            .map(|c| {
                (
                    c.name().to_string(),
                    samples.iter().map(|s| s.value[*c]).collect(),
                )
            })
            .collect();
        Self::new(times, columns)
    }

    /// Read a CSV trace with a header whose first column is the time in
    /// seconds (named `t`, `time` or `time_s`) and whose other columns are
    /// channels in newtons: `t,Fx,Fy,Fz,F1,F2[,extra...]`. Errors name the
    /// line (1 = the header) and the column.
    pub fn from_csv_reader(reader: impl Read) -> Result<Self, ForceError> {
        let (mut rdr, header) = csv_with_header(reader)?;
        if header.is_empty() || header.iter().all(|h| h.is_empty()) {
            return Err(ForceError::Csv {
                line: 1,
                message: "empty file: expected a header t,Fx,Fy,Fz,F1,F2".into(),
            });
        }
        if !["t", "time", "time_s"]
            .iter()
            .any(|n| header[0].eq_ignore_ascii_case(n))
        {
            return Err(ForceError::Csv {
                line: 1,
                message: format!(
                    "first column must be the time 't' in seconds, found '{}'",
                    header[0]
                ),
            });
        }
        let mut times = Vec::new();
        let mut cols: Vec<Vec<f64>> = vec![Vec::new(); header.len() - 1];
        for (i, record) in rdr.records().enumerate() {
            let line = i + 2;
            let record = record.map_err(|e| ForceError::Csv {
                line,
                message: e.to_string(),
            })?;
            if record.len() != header.len() {
                return Err(ForceError::Csv {
                    line,
                    message: format!(
                        "{} fields, but the header has {}",
                        record.len(),
                        header.len()
                    ),
                });
            }
            for (j, field) in record.iter().enumerate() {
                let v: f64 = field.parse().map_err(|_| ForceError::Csv {
                    line,
                    message: format!("column '{}': '{}' is not a number", header[j], field),
                })?;
                if j == 0 {
                    times.push(v);
                } else {
                    cols[j - 1].push(v);
                }
            }
        }
        let named = header[1..].iter().cloned().zip(cols).collect();
        Self::new(times, named).map_err(|e| e.at_csv_line())
    }

    /// Read a CSV trace from a file (see [`ForceTrace::from_csv_reader`]).
    pub fn from_csv_path(path: impl AsRef<Path>) -> Result<Self, ForceError> {
        let path = path.as_ref();
        let file = std::fs::File::open(path).map_err(|source| ForceError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_csv_reader(std::io::BufReader::new(file))
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.times_s.len()
    }

    /// Always false: a trace holds at least one sample.
    pub fn is_empty(&self) -> bool {
        self.times_s.is_empty()
    }

    /// Sample times, seconds, strictly increasing.
    pub fn times_s(&self) -> &[f64] {
        &self.times_s
    }

    /// Duration from the first to the last sample, seconds.
    pub fn duration_s(&self) -> f64 {
        self.times_s[self.times_s.len() - 1] - self.times_s[0]
    }

    /// Column names: the five prosthesis channels first, then the extras.
    pub fn channel_names(&self) -> &[String] {
        &self.names
    }

    /// The forces of a prosthesis channel, newtons.
    pub fn channel(&self, channel: Channel) -> &[f64] {
        &self.columns[channel.index()]
    }

    /// The forces of any channel by name (ASCII case ignored), newtons.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.names
            .iter()
            .position(|n| n.eq_ignore_ascii_case(name))
            .map(|i| self.columns[i].as_slice())
    }

    /// Iterate over (name, forces) for every channel, standard ones first.
    pub fn columns(&self) -> impl Iterator<Item = (&str, &[f64])> {
        self.names
            .iter()
            .map(String::as_str)
            .zip(self.columns.iter().map(Vec::as_slice))
    }

    /// The forces as one array, a row per sample and a column per channel in
    /// [`ForceTrace::channel_names`] order (the five prosthesis channels first),
    /// newtons: the form NumPy-minded users and `ndarray`'s statistics expect.
    ///
    /// ```
    /// use nti_core::Channel;
    /// use nti_forces::ForceTrace;
    /// let cols = ["Fx", "Fy", "Fz", "F1", "F2"]
    ///     .iter()
    ///     .enumerate()
    ///     .map(|(i, n)| (n.to_string(), vec![i as f64, 10.0 + i as f64]))
    ///     .collect();
    /// let trace = ForceTrace::new(vec![0.0, 0.1], cols).unwrap();
    /// let forces = trace.to_array();
    /// assert_eq!(forces.dim(), (2, 5));
    /// assert_eq!(forces[[1, Channel::F1.index()]], 13.0);
    /// // The peak of every channel in one expression.
    /// let peaks = forces.fold_axis(ndarray::Axis(0), 0.0_f64, |m, v| m.max(v.abs()));
    /// assert_eq!(peaks.to_vec(), vec![10.0, 11.0, 12.0, 13.0, 14.0]);
    /// ```
    pub fn to_array(&self) -> Array2<f64> {
        Array2::from_shape_fn((self.len(), self.columns.len()), |(row, col)| {
            self.columns[col][row]
        })
    }

    /// The five prosthesis channels at sample `row`.
    pub fn sample(&self, row: usize) -> Option<Stamped<ProsthesisSample>> {
        let t = *self.times_s.get(row)?;
        let mut s = ProsthesisSample::zero();
        for c in Channel::ALL {
            s[c] = self.columns[c.index()][row];
        }
        Some(Stamped::new(t, s))
    }

    /// Write the trace as CSV with the header `t,Fx,Fy,Fz,F1,F2[,extras]`.
    pub fn write_csv(&self, mut out: impl std::io::Write) -> std::io::Result<()> {
        write!(out, "t")?;
        for n in &self.names {
            write!(out, ",{n}")?;
        }
        writeln!(out)?;
        for (i, t) in self.times_s.iter().enumerate() {
            write!(out, "{t}")?;
            for c in &self.columns {
                write!(out, ",{}", c[i])?;
            }
            writeln!(out)?;
        }
        Ok(())
    }
}

/// A CSV reader of `reader` (fields trimmed) and its header row; a header that cannot
/// be read is an error on line 1.
pub(crate) fn csv_with_header<R: Read>(
    reader: R,
) -> Result<(csv::Reader<R>, Vec<String>), ForceError> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(reader);
    let header = rdr
        .headers()
        .map_err(|e| ForceError::Csv {
            line: 1,
            message: e.to_string(),
        })?
        .iter()
        .map(str::to_string)
        .collect();
    Ok((rdr, header))
}

fn validate_times(times_s: &[f64]) -> Result<(), ForceError> {
    if let Some(row) = times_s.iter().position(|t| !t.is_finite()) {
        return Err(ForceError::NonFinite {
            row,
            column: "t".into(),
            value: times_s[row],
        });
    }
    for (row, w) in times_s.windows(2).enumerate() {
        if w[1] <= w[0] {
            return Err(ForceError::TimeNotIncreasing {
                row: row + 1,
                previous_s: w[0],
                time_s: w[1],
            });
        }
    }
    // Every time step and the duration must be representable (times of ±1e308 are
    // finite, their difference is not).
    if !(times_s[times_s.len() - 1] - times_s[0]).is_finite() {
        return Err(ForceError::Overflow {
            column: "t".into(),
            metric: "duration",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn five(vals: Vec<f64>) -> Vec<(String, Vec<f64>)> {
        Channel::ALL
            .iter()
            .map(|c| (c.name().to_string(), vals.clone()))
            .collect()
    }

    #[test]
    fn empty_trace_is_an_error() {
        assert!(matches!(
            ForceTrace::new(vec![], five(vec![])),
            Err(ForceError::EmptyTrace)
        ));
    }

    #[test]
    fn duplicate_times_name_the_row() {
        let e = ForceTrace::new(vec![0.0, 0.1, 0.1], five(vec![0.0; 3])).unwrap_err();
        assert!(
            matches!(e, ForceError::TimeNotIncreasing { row: 2, .. }),
            "{e}"
        );
    }

    #[test]
    fn unsorted_times_name_the_row() {
        let e = ForceTrace::new(vec![0.0, 0.2, 0.1, 0.3], five(vec![0.0; 4])).unwrap_err();
        assert!(
            matches!(e, ForceError::TimeNotIncreasing { row: 2, .. }),
            "{e}"
        );
    }

    #[test]
    fn nan_force_names_row_and_column() {
        let mut cols = five(vec![0.0; 3]);
        cols[3].1[1] = f64::NAN;
        let e = ForceTrace::new(vec![0.0, 0.1, 0.2], cols).unwrap_err();
        match e {
            ForceError::NonFinite { row, column, .. } => {
                assert_eq!(row, 1);
                assert_eq!(column, "F1");
            }
            other => panic!("unexpected {other}"),
        }
    }

    #[test]
    fn infinite_time_is_rejected() {
        let e = ForceTrace::new(vec![0.0, f64::INFINITY], five(vec![0.0; 2])).unwrap_err();
        assert!(matches!(e, ForceError::NonFinite { row: 1, ref column, .. } if column == "t"));
    }

    #[test]
    fn ragged_column_names_the_column() {
        let mut cols = five(vec![0.0; 3]);
        cols[4].1.pop();
        let e = ForceTrace::new(vec![0.0, 0.1, 0.2], cols).unwrap_err();
        assert!(
            matches!(e, ForceError::RaggedColumn { ref column, len: 2, expected: 3 } if column == "F2")
        );
    }

    #[test]
    fn missing_channel_is_named() {
        let mut cols = five(vec![0.0; 2]);
        cols.remove(2);
        let e = ForceTrace::new(vec![0.0, 0.1], cols).unwrap_err();
        assert!(matches!(
            e,
            ForceError::MissingChannel {
                channel: Channel::Fz
            }
        ));
    }

    #[test]
    fn duplicate_column_is_rejected() {
        let mut cols = five(vec![0.0; 2]);
        cols.push(("fx".into(), vec![0.0; 2]));
        assert!(matches!(
            ForceTrace::new(vec![0.0, 0.1], cols),
            Err(ForceError::DuplicateColumn { .. })
        ));
    }

    #[test]
    fn columns_are_reordered_and_extras_kept() {
        let mut cols = five(vec![1.0, 2.0]);
        cols.reverse();
        cols.insert(0, ("extra".into(), vec![7.0, 8.0]));
        cols[1].1 = vec![5.0, 6.0]; // F2
        let tr = ForceTrace::new(vec![0.0, 1.0], cols).unwrap();
        assert_eq!(tr.channel_names(), ["Fx", "Fy", "Fz", "F1", "F2", "extra"]);
        assert_eq!(tr.channel(Channel::F2), [5.0, 6.0]);
        assert_eq!(tr.column("EXTRA").unwrap(), [7.0, 8.0]);
        assert_eq!(tr.sample(1).unwrap().value[Channel::F2], 6.0);
    }

    #[test]
    fn csv_round_trip() {
        let csv = "t,Fx,Fy,Fz,F1,F2\n0,1,2,3,4,5\n0.5,1.5,2,3,4,-5\n";
        let tr = ForceTrace::from_csv_reader(csv.as_bytes()).unwrap();
        let mut out = Vec::new();
        tr.write_csv(&mut out).unwrap();
        let back = ForceTrace::from_csv_reader(out.as_slice()).unwrap();
        assert_eq!(tr, back);
        assert_eq!(back.channel(Channel::F2), [5.0, -5.0]);
    }

    #[test]
    fn csv_errors_name_the_line() {
        let bad = [
            ("", 1),
            ("x,Fx,Fy,Fz,F1,F2\n", 1),
            ("t,Fx,Fy,Fz,F1,F2\n0,1,2,3,4,5\n0.1,1,2,3\n", 3),
            ("t,Fx,Fy,Fz,F1,F2\n0,1,2,abc,4,5\n", 2),
            ("t,Fx,Fy,Fz,F1,F2\n0,1,2,3,4,5\n0,1,2,3,4,5\n", 3),
            ("t,Fx,Fy,Fz,F1,F2\n0,1,2,3,4,5\n1,1,2,NaN,4,5\n", 3),
        ];
        for (text, line) in bad {
            match ForceTrace::from_csv_reader(text.as_bytes()) {
                Err(ForceError::Csv { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
                other => panic!("{text:?}: unexpected {other:?}"),
            }
        }
    }

    #[test]
    fn csv_header_only_is_an_empty_trace() {
        let e = ForceTrace::from_csv_reader("t,Fx,Fy,Fz,F1,F2\n".as_bytes()).unwrap_err();
        assert!(e.to_string().contains("no samples"), "{e}");
    }
}
