//! PNG plots of estimates against truth, like the seeds' figures: AoA, sideslip, airspeed
//! and wind N/E/D over time, one line per estimator, truth in black.

use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// DejaVu Sans, embedded so that plots need no system fonts (licence in
/// `ground/assets/DejaVuSans-LICENSE.txt`).
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "airdata-sans";

fn font() -> Result<(), String> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    ok.then_some(())
        .ok_or_else(|| "cannot load the embedded font".to_string())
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

fn range(panel: &Panel) -> (f64, f64, f64, f64) {
    let all = panel
        .truth
        .iter()
        .chain(panel.estimates.iter().flat_map(|(_, v)| v.iter()));
    let (mut t0, mut t1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(t, y) in all {
        if t.is_finite() && y.is_finite() {
            t0 = t0.min(t);
            t1 = t1.max(t);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if t0 > t1 {
        return (0.0, 1.0, -1.0, 1.0);
    }
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    (t0, t1.max(t0 + 1e-3), y0 - pad, y1 + pad)
}

/// Draws the panels stacked in one PNG.
pub fn plot_panels(path: &Path, panels: &[Panel]) -> Result<(), String> {
    font()?;
    let height = 260 * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (1400, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let (t0, t1, y0, y1) = range(panel);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FAMILY, 20))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .label_style((FAMILY, 13))
            .draw()
            .map_err(|e| e.to_string())?;
        if !panel.truth.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    panel.truth.iter().copied(),
                    BLACK.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?
                .label("truth")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
        }
        for (k, (name, data)) in panel.estimates.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            chart
                .draw_series(LineSeries::new(data.iter().copied(), color))
                .map_err(|e| e.to_string())?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
        }
        chart
            .configure_series_labels()
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}
