//! Pictures for people: the force-trace plot and the paper's radar chart,
//! as PNG or SVG (chosen by the file extension), drawn with `plotters` and
//! an embedded DejaVu Sans font so that no system font library is needed.

use crate::{ForceError, ForceTrace, GroupSummary, ReferenceRow, SafetyThresholds};
use nti_core::Channel;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();
const FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn ensure_font() {
    FONT.call_once(|| {
        // The embedded font is known to be valid; an error here would only
        // mean text is not drawn, which the drawing calls then report.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT_BYTES);
    });
}

const CHANNEL_COLOURS: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
];

enum Format {
    Png,
    Svg,
}

fn format_of(path: &Path) -> Result<Format, ForceError> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("png") => Ok(Format::Png),
        Some("svg") => Ok(Format::Svg),
        _ => Err(ForceError::Plot(format!(
            "{}: the file name must end in .png or .svg",
            path.display()
        ))),
    }
}

fn render(
    path: &Path,
    size: (u32, u32),
    draw_png: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<(), String>,
    draw_svg: impl FnOnce(&DrawingArea<SVGBackend, Shift>) -> Result<(), String>,
) -> Result<(), ForceError> {
    ensure_font();
    let err = |e: String| ForceError::Plot(format!("{}: {e}", path.display()));
    match format_of(path)? {
        Format::Png => {
            let root = BitMapBackend::new(path, size).into_drawing_area();
            draw_png(&root).map_err(err)?;
            root.present().map_err(|e| err(e.to_string()))
        }
        Format::Svg => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw_svg(&root).map_err(err)?;
            root.present().map_err(|e| err(e.to_string()))
        }
    }
}

/// Plot the five prosthesis channels against time with the impulse
/// threshold, the training-filter line and the safety peak limit drawn
/// (as ± lines). The format follows the extension (`.png` or `.svg`).
pub fn plot_force_trace(
    trace: &ForceTrace,
    impulse_threshold_n: f64,
    thresholds: &SafetyThresholds,
    title: &str,
    path: impl AsRef<Path>,
) -> Result<(), ForceError> {
    let path = path.as_ref();
    render(
        path,
        (960, 540),
        |root| draw_trace(root, trace, impulse_threshold_n, thresholds, title),
        |root| draw_trace(root, trace, impulse_threshold_n, thresholds, title),
    )
}

/// Largest |coordinate| put on an axis: differences and sums of two such values (and a
/// few percent of padding) stay finite, which the tick generator needs.
const AXIS_LIMIT: f64 = f64::MAX / 8.0;

/// Smallest axis span relative to the magnitude of its ends: keeps ticks distinct in
/// f64 (a span below the ends' rounding step makes the tick loop spin forever).
const MIN_RELATIVE_SPAN: f64 = 1e-6;

/// An axis range `lo..hi` that any finite (or infinite) ends turn into: ends clamped
/// to ±[`AXIS_LIMIT`], ordered, and widened around their middle to at least `min_span`
/// and [`MIN_RELATIVE_SPAN`] of their magnitude. Ranges that are already fine are
/// returned unchanged.
fn plottable_range(lo: f64, hi: f64, min_span: f64) -> (f64, f64) {
    let clamp = |v: f64| {
        if v.is_nan() {
            0.0
        } else {
            v.clamp(-AXIS_LIMIT, AXIS_LIMIT)
        }
    };
    let (lo, hi) = (clamp(lo), clamp(hi));
    let (lo, hi) = if hi < lo { (hi, lo) } else { (lo, hi) };
    let span = (lo.abs().max(hi.abs()) * MIN_RELATIVE_SPAN).max(min_span);
    if hi - lo >= span {
        return (lo, hi);
    }
    let mid = lo / 2.0 + hi / 2.0;
    (mid - span / 2.0, mid + span / 2.0)
}

/// Largest ratio of the ends of a log axis: the tick generator needs `hi / lo` finite.
const MAX_LOG_RATIO: f64 = 1e300;

/// A positive range for a log axis: ends clamped to [`f64::MIN_POSITIVE`,
/// [`AXIS_LIMIT`]], at least a factor 2 and at most [`MAX_LOG_RATIO`] apart (the
/// lower end is raised).
fn plottable_log_range(lo: f64, hi: f64) -> (f64, f64) {
    let clamp = |v: f64| {
        if v.is_nan() {
            1.0
        } else {
            v.clamp(f64::MIN_POSITIVE, AXIS_LIMIT)
        }
    };
    let (lo, hi) = (clamp(lo), clamp(hi));
    let (lo, hi) = if hi < lo { (hi, lo) } else { (lo, hi) };
    let lo = lo.max(hi / MAX_LOG_RATIO);
    if hi >= lo * 2.0 {
        (lo, hi)
    } else if hi <= AXIS_LIMIT / 2.0 {
        (lo, lo * 2.0)
    } else {
        (hi / 2.0, hi)
    }
}

fn draw_trace<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    trace: &ForceTrace,
    impulse_threshold_n: f64,
    thresholds: &SafetyThresholds,
    title: &str,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let t = trace.times_s();
    let (t0, t1) = plottable_range(t[0], t[t.len() - 1], 1.0);
    let fmax = Channel::ALL
        .iter()
        .map(|c| crate::peak_abs_n(trace.channel(*c)))
        .fold(thresholds.max_peak_n, f64::max);
    let fmin = Channel::ALL
        .iter()
        .flat_map(|c| trace.channel(*c).iter().copied())
        .fold(0.0_f64, f64::min);
    let y_lo = if fmin < -0.5 {
        -(fmax * 1.1)
    } else {
        fmin.min(0.0) - 0.2
    };
    let (y_lo, y_hi) = plottable_range(y_lo, fmax * 1.1, 1.0);
    // Points beyond the axes (only values near f64::MAX) are drawn on its edge.
    let on_chart = |(x, y): (f64, f64)| (x.clamp(t0, t1), y.clamp(y_lo, y_hi));
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(t0..t1, y_lo..y_hi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("force (N)")
        .light_line_style(WHITE)
        .draw()
        .map_err(e)?;
    let lines = [
        (
            impulse_threshold_n,
            "impulse threshold",
            RGBColor(120, 120, 120),
        ),
        (
            thresholds.filter_limits().max_peak_n,
            "training filter",
            RGBColor(230, 160, 0),
        ),
        (thresholds.max_peak_n, "safety limit", RGBColor(200, 0, 0)),
    ];
    for (level, label, colour) in lines {
        for sign in [1.0, -1.0] {
            if sign * level < y_lo {
                continue;
            }
            let series = chart
                .draw_series(DashedLineSeries::new(
                    [(t0, sign * level), (t1, sign * level)].map(on_chart),
                    6,
                    4,
                    colour.stroke_width(1),
                ))
                .map_err(e)?;
            if sign > 0.0 {
                series
                    .label(format!("{label} {level:.1} N"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(1))
                    });
            }
        }
    }
    for c in Channel::ALL {
        let colour = CHANNEL_COLOURS[c.index()];
        chart
            .draw_series(LineSeries::new(
                t.iter()
                    .copied()
                    .zip(trace.channel(c).iter().copied())
                    .map(on_chart),
                colour.stroke_width(2),
            ))
            .map_err(e)?
            .label(c.name())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
    }
    draw_legend(&mut chart).map_err(e)?;
    Ok(())
}

/// The legend box shared by the line plots: upper right, translucent white.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
}

/// A named series of (x, y) points for [`plot_lines`].
#[derive(Debug, Clone, PartialEq)]
pub struct NamedSeries {
    /// Legend label.
    pub name: String,
    /// The points, in drawing order.
    pub points: Vec<(f64, f64)>,
}

/// A plain line plot of several series (for example a training loss
/// curve), with a legend. Non-finite points are skipped. The format follows
/// the extension (`.png` or `.svg`); `log_y` draws the y axis in log scale
/// (non-positive values are then skipped too).
pub fn plot_lines(
    series: &[NamedSeries],
    title: &str,
    x_label: &str,
    y_label: &str,
    log_y: bool,
    path: impl AsRef<Path>,
) -> Result<(), ForceError> {
    let keep = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite() && (!log_y || y > 0.0);
    let clean: Vec<(String, Vec<(f64, f64)>)> = series
        .iter()
        .map(|s| {
            (
                s.name.clone(),
                s.points.iter().copied().filter(keep).collect(),
            )
        })
        .collect();
    let all: Vec<(f64, f64)> = clean.iter().flat_map(|(_, p)| p.iter().copied()).collect();
    if all.is_empty() {
        return Err(ForceError::Plot(
            "line plot: no finite points to draw".into(),
        ));
    }
    let path = path.as_ref();
    render(
        path,
        (900, 520),
        |root| draw_lines(root, &clean, &all, title, x_label, y_label, log_y),
        |root| draw_lines(root, &clean, &all, title, x_label, y_label, log_y),
    )
}

fn draw_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    series: &[(String, Vec<(f64, f64)>)],
    all: &[(f64, f64)],
    title: &str,
    x_label: &str,
    y_label: &str,
    log_y: bool,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (mut x0, mut x1) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (mut y0, mut y1) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    if x1 <= x0 {
        x1 = x0 + 1.0;
        x0 -= 1.0;
    }
    if y1 <= y0 {
        y1 = y0.abs().max(1.0) + y0;
        y0 = if log_y { y0 * 0.5 } else { y0 - 1.0 };
    }
    let (x0, x1) = plottable_range(x0, x1, 1e-300);
    let (y0, y1) = if log_y {
        let (lo, hi) = plottable_log_range(y0, y1 * 1.05);
        (lo, hi / 1.05)
    } else {
        let (lo, hi) = plottable_range(y0, y1, 1e-300);
        let pad = 0.05 * (hi - lo);
        plottable_range(lo - pad, hi + pad, 1e-300)
    };
    let on_chart = |&(x, y): &(f64, f64)| (x.clamp(x0, x1), y.clamp(y0, y1));
    let mut builder = ChartBuilder::on(root);
    builder
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60);
    let colour = |k: usize| GROUP_COLOURS[k % GROUP_COLOURS.len()];
    macro_rules! finish {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(y_label)
                .light_line_style(WHITE)
                .draw()
                .map_err(e)?;
            for (k, (name, pts)) in series.iter().enumerate() {
                let c = colour(k);
                chart
                    .draw_series(LineSeries::new(pts.iter().map(on_chart), c.stroke_width(2)))
                    .map_err(e)?
                    .label(name.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                    });
            }
            draw_legend(&mut chart).map_err(e)?;
        }};
    }
    if log_y {
        finish!(builder
            .build_cartesian_2d(x0..x1, (y0..y1 * 1.05).log_scale())
            .map_err(e)?);
    } else {
        finish!(builder.build_cartesian_2d(x0..x1, y0..y1).map_err(e)?);
    }
    Ok(())
}

/// One polygon of the radar chart: a group's success rate, time, and the
/// peak and log-impulse of the two channels the paper shows (Fx and F2).
#[derive(Debug, Clone, PartialEq)]
pub struct RadarSeries {
    /// Legend label.
    pub name: String,
    /// Success rate, 0..1.
    pub success_rate: f64,
    /// Mean time, seconds.
    pub time_s: f64,
    /// Mean peak of Fx, newtons.
    pub peak_fx_n: f64,
    /// Mean peak of F2, newtons.
    pub peak_f2_n: f64,
    /// Mean log-impulse of Fx.
    pub log_impulse_fx: f64,
    /// Mean log-impulse of F2.
    pub log_impulse_f2: f64,
}

impl RadarSeries {
    /// The axis names, in drawing order (clockwise from the top).
    pub const AXES: [&'static str; 6] = [
        "success", "time", "peak Fx", "peak F2", "ln I Fx", "ln I F2",
    ];

    /// From a row of our evaluation table (NaN where a mean is undefined).
    pub fn from_summary(row: &GroupSummary) -> Self {
        let m = |s: &crate::Stat| s.mean.unwrap_or(f64::NAN);
        Self {
            name: row.group.clone(),
            success_rate: row.success_rate,
            time_s: m(&row.time_s),
            peak_fx_n: m(&row.peak_n[Channel::Fx.index()]),
            peak_f2_n: m(&row.peak_n[Channel::F2.index()]),
            log_impulse_fx: m(&row.log_impulse[Channel::Fx.index()]),
            log_impulse_f2: m(&row.log_impulse[Channel::F2.index()]),
        }
    }

    /// From a row of a Table-I-shaped CSV (for example the paper's).
    pub fn from_reference(row: &ReferenceRow) -> Self {
        Self {
            name: row.group.clone(),
            success_rate: row.success_rate,
            time_s: row.time_s,
            peak_fx_n: row.peak_n[Channel::Fx.index()],
            peak_f2_n: row.peak_n[Channel::F2.index()],
            log_impulse_fx: row.ln_impulse[Channel::Fx.index()],
            log_impulse_f2: row.ln_impulse[Channel::F2.index()],
        }
    }

    /// Scores on [`RadarSeries::AXES`], each in [0, 1] with larger better:
    /// the success rate itself, and `1 − value / limit` for the others,
    /// with the safety thresholds as limits (so a group at a threshold
    /// scores 0 on that axis; NaN scores 0).
    pub fn scores(&self, thresholds: &SafetyThresholds) -> [f64; 6] {
        let lower_better = |v: f64, limit: f64| {
            if v.is_finite() {
                (1.0 - v / limit).clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        [
            if self.success_rate.is_finite() {
                self.success_rate.clamp(0.0, 1.0)
            } else {
                0.0
            },
            lower_better(self.time_s, thresholds.max_time_s),
            lower_better(self.peak_fx_n, thresholds.max_peak_n),
            lower_better(self.peak_f2_n, thresholds.max_peak_n),
            lower_better(self.log_impulse_fx, thresholds.max_log_impulse),
            lower_better(self.log_impulse_f2, thresholds.max_log_impulse),
        ]
    }
}

/// Draw the radar chart of several groups overlaid, with a legend. The
/// format follows the extension (`.png` or `.svg`).
pub fn plot_radar(
    series: &[RadarSeries],
    thresholds: &SafetyThresholds,
    title: &str,
    path: impl AsRef<Path>,
) -> Result<(), ForceError> {
    if series.is_empty() {
        return Err(ForceError::Plot("radar chart: no groups to draw".into()));
    }
    let path = path.as_ref();
    render(
        path,
        (800, 640),
        |root| draw_radar(root, series, thresholds, title),
        |root| draw_radar(root, series, thresholds, title),
    )
}

const GROUP_COLOURS: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(23, 190, 207),
];

fn draw_radar<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    series: &[RadarSeries],
    thresholds: &SafetyThresholds,
    title: &str,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (w, h) = root.dim_in_pixel();
    let (cx, cy) = (w as f64 * 0.36, h as f64 * 0.52);
    let radius = (w.min(h) as f64) * 0.32;
    let n = RadarSeries::AXES.len();
    let at = |axis: usize, r: f64| -> (i32, i32) {
        let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::TAU * axis as f64 / n as f64;
        (
            (cx + r * radius * a.cos()).round() as i32,
            (cy + r * radius * a.sin()).round() as i32,
        )
    };
    root.draw(&Text::new(
        title.to_string(),
        (20, 16),
        ("sans-serif", 22).into_font(),
    ))
    .map_err(e)?;
    let grid = RGBColor(200, 200, 200);
    for ring in [0.25, 0.5, 0.75, 1.0] {
        let mut pts: Vec<_> = (0..n).map(|i| at(i, ring)).collect();
        pts.push(pts[0]);
        root.draw(&PathElement::new(pts, grid.stroke_width(1)))
            .map_err(e)?;
    }
    for (i, name) in RadarSeries::AXES.iter().enumerate() {
        root.draw(&PathElement::new(
            vec![at(i, 0.0), at(i, 1.0)],
            grid.stroke_width(1),
        ))
        .map_err(e)?;
        let (x, y) = at(i, 1.14);
        let style = ("sans-serif", 16).into_font().color(&BLACK).pos(
            plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Center,
            ),
        );
        root.draw(&Text::new(name.to_string(), (x, y), style))
            .map_err(e)?;
    }
    for (k, s) in series.iter().enumerate() {
        let colour = GROUP_COLOURS[k % GROUP_COLOURS.len()];
        let scores = s.scores(thresholds);
        let pts: Vec<_> = (0..n).map(|i| at(i, scores[i])).collect();
        root.draw(&Polygon::new(pts.clone(), colour.mix(0.12).filled()))
            .map_err(e)?;
        let mut closed = pts;
        closed.push(closed[0]);
        root.draw(&PathElement::new(closed, colour.stroke_width(2)))
            .map_err(e)?;
        let (lx, ly) = ((w as f64 * 0.66) as i32, 60 + 24 * k as i32);
        root.draw(&Rectangle::new(
            [(lx, ly - 6), (lx + 18, ly + 6)],
            colour.filled(),
        ))
        .map_err(e)?;
        root.draw(&Text::new(
            s.name.clone(),
            (lx + 24, ly - 8),
            ("sans-serif", 15).into_font(),
        ))
        .map_err(e)?;
    }
    let note = "larger is better: success rate; 1 - value/limit for the rest";
    root.draw(&Text::new(
        note,
        (20, h as i32 - 24),
        ("sans-serif", 13).into_font().color(&RGBColor(90, 90, 90)),
    ))
    .map_err(e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace() -> ForceTrace {
        let t: Vec<f64> = (0..200).map(|i| i as f64 * 0.05).collect();
        let cols = Channel::ALL
            .iter()
            .map(|c| {
                let k = c.index() as f64;
                (
                    c.name().to_string(),
                    t.iter().map(|x| (x + k).sin() * (1.0 + k * 0.5)).collect(),
                )
            })
            .collect();
        ForceTrace::new(t, cols).unwrap()
    }

    #[test]
    fn trace_plot_writes_png_and_svg() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["trace.png", "trace.svg"] {
            let p = dir.path().join(name);
            plot_force_trace(&trace(), 1.5, &SafetyThresholds::default(), "test", &p).unwrap();
            assert!(std::fs::metadata(&p).unwrap().len() > 1000);
        }
        let png = image::open(dir.path().join("trace.png")).unwrap();
        assert_eq!((png.width(), png.height()), (960, 540));
        let svg = std::fs::read_to_string(dir.path().join("trace.svg")).unwrap();
        assert!(svg.contains("F2") && svg.contains("safety limit"));
    }

    #[test]
    fn unknown_extension_is_an_error() {
        let e = plot_force_trace(&trace(), 1.5, &SafetyThresholds::default(), "t", "x.jpg")
            .unwrap_err();
        assert!(e.to_string().contains(".png or .svg"));
    }

    #[test]
    fn line_plot_draws_a_log_loss_curve_and_rejects_empty_input() {
        let dir = tempfile::tempdir().unwrap();
        let s = NamedSeries {
            name: "train".into(),
            points: (1..100).map(|i| (i as f64, 1.0 / i as f64)).collect(),
        };
        let p = dir.path().join("loss.png");
        plot_lines(&[s], "loss", "step", "loss", true, &p).unwrap();
        assert!(std::fs::metadata(&p).unwrap().len() > 1000);
        let empty = NamedSeries {
            name: "x".into(),
            points: vec![(0.0, f64::NAN)],
        };
        assert!(plot_lines(&[empty], "t", "x", "y", false, dir.path().join("e.svg")).is_err());
    }

    #[test]
    fn radar_scores_are_normalised_so_larger_is_better() {
        let s = RadarSeries {
            name: "x".into(),
            success_rate: 0.9,
            time_s: 10.0,
            peak_fx_n: 2.5,
            peak_f2_n: 6.0,
            log_impulse_fx: 0.25,
            log_impulse_f2: f64::NAN,
        };
        let sc = s.scores(&SafetyThresholds::default());
        assert_eq!(sc, [0.9, 0.5, 0.5, 0.0, 0.75, 0.0]);
    }

    #[test]
    fn radar_chart_draws_overlaid_groups() {
        let dir = tempfile::tempdir().unwrap();
        let rows = crate::read_reference_csv(
            std::fs::File::open(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../testdata/table1.csv"
            ))
            .unwrap(),
        )
        .unwrap();
        let series: Vec<_> = rows.iter().map(RadarSeries::from_reference).collect();
        let p = dir.path().join("radar.svg");
        plot_radar(&series, &SafetyThresholds::default(), "Table I", &p).unwrap();
        let svg = std::fs::read_to_string(&p).unwrap();
        assert!(svg.contains("racct") && svg.contains("peak F2"));
        assert!(plot_radar(
            &[],
            &SafetyThresholds::default(),
            "none",
            dir.path().join("e.png")
        )
        .is_err());
    }
}
