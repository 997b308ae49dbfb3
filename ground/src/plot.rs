//! PNG plots of estimates against truth, like the seeds' figures: AoA, sideslip, airspeed
//! and wind N/E/D over time, one line per estimator, truth in black.

use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// DejaVu Sans, embedded so that plots need no system fonts (licence in
/// `ground/assets/DejaVuSans-LICENSE.txt`).
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "airdata-sans";

/// Why a plot could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The embedded font did not load.
    #[error("cannot load the embedded font")]
    Font,
    /// Drawing or writing the file failed.
    #[error("cannot draw {path}: {message}")]
    Draw {
        /// The PNG.
        path: std::path::PathBuf,
        /// The drawing library's message.
        message: String,
    },
}

/// The error of drawing `path`.
fn draw<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> PlotError + '_ {
    move |e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    ok.then_some(()).ok_or(PlotError::Font)
}

/// One quantity over time: truth (optional) and one series per estimator.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Title with unit.
    pub title: String,
    /// Truth samples (t, value).
    pub truth: Vec<(f64, f64)>,
    /// (estimator name, samples).
    pub estimates: Vec<(String, Vec<(f64, f64)>)>,
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// The largest span an axis shows; beyond it the axis shows the central 98 % of the
/// values (a log with values near 1e308 made the span infinite and plotting never ended).
const MAX_SPAN: f64 = 1e9;

/// An axis range that holds the finite values, padded by `pad_frac`, never infinite.
fn axis(mut v: Vec<f64>, pad_frac: f64, min_span: f64) -> Option<(f64, f64)> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let (mut lo, mut hi) = (v[0], v[v.len() - 1]);
    if !(hi - lo).is_finite() || hi - lo > MAX_SPAN {
        let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
        (lo, hi) = (q(0.01), q(0.99));
        if !(hi - lo).is_finite() || hi - lo > MAX_SPAN {
            return None;
        }
    }
    let pad = ((hi - lo) * pad_frac).max(min_span);
    Some((lo - pad, hi + pad))
}

fn range(panel: &Panel) -> (f64, f64, f64, f64) {
    let all: Vec<(f64, f64)> = panel
        .truth
        .iter()
        .chain(panel.estimates.iter().flat_map(|(_, v)| v.iter()))
        .copied()
        .filter(|(t, y)| t.is_finite() && y.is_finite())
        .collect();
    let t = axis(all.iter().map(|p| p.0).collect(), 0.0, 1e-3);
    let y = axis(all.iter().map(|p| p.1).collect(), 0.05, 1e-3);
    match (t, y) {
        (Some((t0, t1)), Some((y0, y1))) => (t0, t1, y0, y1),
        _ => (0.0, 1.0, -1.0, 1.0),
    }
}

/// Draws the panels stacked in one PNG.
pub fn plot_panels(path: &Path, panels: &[Panel]) -> Result<(), PlotError> {
    font()?;
    let height = 260 * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (1400, height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw(path))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let (t0, t1, y0, y1) = range(panel);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FAMILY, 20))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(draw(path))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .label_style((FAMILY, 13))
            .draw()
            .map_err(draw(path))?;
        if !panel.truth.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    panel.truth.iter().copied(),
                    BLACK.stroke_width(2),
                ))
                .map_err(draw(path))?
                .label("truth")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
        }
        for (k, (name, data)) in panel.estimates.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            chart
                .draw_series(LineSeries::new(data.iter().copied(), color))
                .map_err(draw(path))?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
        }
        chart
            .configure_series_labels()
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(draw(path))?;
    }
    root.present().map_err(draw(path))
}

/// The residuals of a diagnosis, before and after, per channel: over time (`vs_condition`
/// false) or against the AoA and the airspeed of the flight condition (true).
pub fn plot_residuals(
    d: &airdata::diagnose::Diagnosis,
    path: &Path,
    vs_condition: bool,
) -> Result<(), PlotError> {
    use airdata::diagnose::CHANNELS;
    let s = &d.series;
    let channels: Vec<usize> = (0..CHANNELS.len())
        .filter(|&c| s.before.iter().any(|r| r[c].is_finite()))
        .collect();
    let unit = |c: usize| airdata::diagnose::Residual::ALL[c].unit();
    if !vs_condition {
        let panels: Vec<Panel> = channels
            .iter()
            .map(|&c| Panel {
                title: format!("residual {} ({})", CHANNELS[c], unit(c)),
                truth: Vec::new(),
                estimates: vec![
                    (
                        "before".into(),
                        s.t_s
                            .iter()
                            .zip(&s.before)
                            .map(|(t, r)| (*t, r[c]))
                            .collect(),
                    ),
                    (
                        "after".into(),
                        s.t_s
                            .iter()
                            .zip(&s.after)
                            .map(|(t, r)| (*t, r[c]))
                            .collect(),
                    ),
                ],
            })
            .collect();
        return plot_panels(path, &panels);
    }
    font()?;
    let rows = channels.len().max(1);
    let root = BitMapBackend::new(path, (1400, 260 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(draw(path))?;
    let areas = root.split_evenly((rows, 2));
    type Getter = fn(&airdata::diagnose::Condition) -> f64;
    let conds: [(&str, Getter); 2] = [
        ("AoA (deg)", |c| c.alpha_deg),
        ("airspeed (m/s)", |c| c.airspeed_mps),
    ];
    for (i, &c) in channels.iter().enumerate() {
        for (j, (xname, get)) in conds.iter().enumerate() {
            let area = &areas[2 * i + j];
            let pts = |rs: &Vec<[f64; 7]>| -> Vec<(f64, f64)> {
                s.condition
                    .iter()
                    .zip(rs)
                    .map(|(k, r)| (get(k), r[c]))
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .collect()
            };
            let (b, a) = (pts(&s.before), pts(&s.after));
            let panel = Panel {
                title: String::new(),
                truth: Vec::new(),
                estimates: vec![("".into(), b.clone()), ("".into(), a.clone())],
            };
            let (x0, x1, y0, y1) = range(&panel);
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("residual {} ({}) against {xname}", CHANNELS[c], unit(c)),
                    (FAMILY, 18),
                )
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(60)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(draw(path))?;
            chart
                .configure_mesh()
                .x_desc(*xname)
                .label_style((FAMILY, 13))
                .draw()
                .map_err(draw(path))?;
            for (k, (label, data)) in [("before", b), ("after", a)].into_iter().enumerate() {
                let color = COLORS[k];
                chart
                    .draw_series(data.iter().map(|p| Circle::new(*p, 1, color.filled())))
                    .map_err(draw(path))?
                    .label(label)
                    .legend(move |(x, y)| Circle::new((x + 8, y), 3, color.filled()));
            }
            chart
                .configure_series_labels()
                .label_font((FAMILY, 13))
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(draw(path))?;
        }
    }
    root.present().map_err(draw(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extreme_values_give_a_finite_axis_and_a_figure() {
        let panel = Panel {
            title: "alpha (deg)".into(),
            truth: (0..100).map(|k| (f64::from(k), f64::from(k % 7))).collect(),
            estimates: vec![(
                "wenz2016".into(),
                vec![(1.0, 1e308), (2.0, -1e308), (3.0, f64::NAN), (4.0, 2.0)],
            )],
        };
        let (t0, t1, y0, y1) = range(&panel);
        assert!([t0, t1, y0, y1].iter().all(|x| x.is_finite()));
        assert!(y1 - y0 < 100.0, "{y0} {y1}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.png");
        let started = std::time::Instant::now();
        plot_panels(&path, &[panel]).unwrap();
        assert!(started.elapsed().as_secs() < 30);
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
        // nothing finite: a default axis
        let empty = Panel {
            title: "x".into(),
            truth: vec![(f64::INFINITY, 1.0), (1.0, f64::NAN)],
            estimates: vec![],
        };
        assert_eq!(range(&empty), (0.0, 1.0, -1.0, 1.0));
    }
}
