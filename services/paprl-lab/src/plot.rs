//! Learning-curve plots, PNG and SVG from the same drawing code (`plotters`): the moving-average
//! reward against episodes, one line per method (the mean over seeds) with a band (the 95 %
//! bootstrap interval over seeds), the oracle, random, robust-oracle, start-shifted-oracle and
//! best-constant references as dashed lines, and vertical markers where objects join or leave.
//! Text uses DejaVu Sans compiled into the binary (no system fonts needed).

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::error::LabError;
use crate::stats;

/// One method's curves over seeds, already smoothed, all of one length.
pub struct Series {
    pub label: String,
    pub per_seed: Vec<Vec<f64>>,
}

/// Everything one plot shows.
pub struct Figure {
    pub title: String,
    /// What the x axis counts ("episode", or episodes since a change).
    pub x_label: String,
    pub series: Vec<Series>,
    /// Horizontal references: (label, value).
    pub references: Vec<(String, f64)>,
    /// Vertical markers: (episode, label).
    pub markers: Vec<(u64, String)>,
    /// Episodes in the series' moving average, for the axis label.
    pub smoothing: usize,
}

/// Points drawn per line: enough for the eye, few enough that the band's per-point bootstrap
/// stays cheap.
pub const POINTS: usize = 400;
/// Bootstrap resamples behind each band point.
const BAND_RESAMPLES_SEED: u64 = 11;

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

const REFERENCE_COLOURS: [RGBColor; 5] =
    [BLACK, RGBColor(120, 120, 120), RGBColor(40, 60, 170), RGBColor(130, 40, 140), RGBColor(170, 70, 10)];

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is ours and valid; a failure would only mean text renders as nothing.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

fn plot_err(e: impl std::fmt::Display) -> LabError {
    LabError::Preset(format!("drawing the plot: {e}"))
}

/// (episode, mean, lo, hi) at up to [`POINTS`] evenly spaced episodes.
fn band(per_seed: &[Vec<f64>]) -> Vec<(f64, f64, f64, f64)> {
    let n = per_seed.iter().map(Vec::len).min().unwrap_or(0);
    let step = n.div_ceil(POINTS).max(1);
    (0..n)
        .step_by(step)
        .map(|i| {
            let at: Vec<f64> = per_seed.iter().map(|c| c[i]).collect();
            let e = stats::bootstrap(&at, stats::mean, BAND_RESAMPLES_SEED + i as u64);
            ((i + 1) as f64, e.value, e.lo, e.hi)
        })
        .collect()
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), LabError>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(plot_err)?;
    let bands: Vec<Vec<(f64, f64, f64, f64)>> = fig.series.iter().map(|s| band(&s.per_seed)).collect();
    let x_max = bands.iter().flat_map(|b| b.last().map(|p| p.0)).fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(root)
        .caption(&fig.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..x_max, 0.0..1.0)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(&fig.x_label)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc(format!("reward ({}-episode moving average)", fig.smoothing))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(plot_err)?;
    for (i, (s, b)) in fig.series.iter().zip(&bands).enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        let upper: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.3)).collect();
        let lower: Vec<(f64, f64)> = b.iter().rev().map(|p| (p.0, p.2)).collect();
        chart
            .draw_series(std::iter::once(Polygon::new([upper, lower].concat(), c.mix(0.18).filled())))
            .map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), c.stroke_width(2)))
            .map_err(plot_err)?
            .label(&s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    // Labels staggered across the width so that close lines stay readable.
    let stagger = 0.96 / fig.references.len().max(1) as f64;
    for (i, (label, v)) in fig.references.iter().enumerate() {
        // In the order the experiment adds them: oracle black, random grey, robust oracle blue,
        // start-shifted oracle purple, best constant rust.
        let c = REFERENCE_COLOURS[i.min(REFERENCE_COLOURS.len() - 1)];
        let dashes: Vec<(f64, f64)> = (0..40)
            .filter(|k| k % 2 == 0)
            .flat_map(|k| [(x_max * k as f64 / 40.0, *v), (x_max * (k + 1) as f64 / 40.0, *v)])
            .collect();
        for seg in dashes.chunks(2) {
            chart.draw_series(LineSeries::new(seg.iter().copied(), c.stroke_width(1))).map_err(plot_err)?;
        }
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{label} {v:.3}"),
                (x_max * (0.01 + stagger * i as f64), v + 0.02),
                ("sans-serif", 13),
            )))
            .map_err(plot_err)?;
    }
    for (episode, label) in &fig.markers {
        let x = *episode as f64;
        chart
            .draw_series(LineSeries::new([(x, 0.0), (x, 1.0)], RGBColor(90, 90, 90).stroke_width(1)))
            .map_err(plot_err)?;
        chart
            .draw_series(std::iter::once(Text::new(label.clone(), (x + x_max * 0.005, 0.97), ("sans-serif", 12))))
            .map_err(plot_err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

/// Writes `{stem}.png` and `{stem}.svg` (a stem with a dot in it, `ta-wd0.3`, keeps it whole).
pub fn write(fig: &Figure, stem: &Path) -> Result<(), LabError> {
    register_font();
    let png = paprl_core::server::with_suffix(stem, ".png");
    let svg = paprl_core::server::with_suffix(stem, ".svg");
    {
        let root = BitMapBackend::new(&png, (960, 600)).into_drawing_area();
        draw(&root, fig)?;
    }
    {
        let root = SVGBackend::new(&svg, (960, 600)).into_drawing_area();
        draw(&root, fig)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_and_svg_are_written_with_every_line() {
        let dir = tempfile::tempdir().unwrap();
        let curve = |k: f64| (0..1000).map(|i| (i as f64 / 1000.0) * k).collect::<Vec<_>>();
        let fig = Figure {
            smoothing: 100,
            title: "test".into(),
            x_label: "episode".into(),
            series: vec![
                Series { label: "a".into(), per_seed: vec![curve(0.9), curve(0.8), curve(0.7)] },
                Series { label: "b".into(), per_seed: vec![curve(0.3), curve(0.4)] },
            ],
            // As many references as an experiment draws: each line is drawn and labelled.
            references: vec![
                ("oracle".into(), 0.95),
                ("random".into(), 0.2),
                ("robust".into(), 0.7),
                ("shifted".into(), 0.75),
                ("constant".into(), 0.5),
            ],
            markers: vec![(500, "join".into())],
        };
        // A preset name may hold a dot; the files keep the whole of it.
        let stem = dir.path().join("fig-wd0.3");
        write(&fig, &stem).unwrap();
        let png = std::fs::metadata(dir.path().join("fig-wd0.3.png")).unwrap().len();
        assert!(png > 10_000, "PNG of {png} bytes");
        let svg = std::fs::read_to_string(dir.path().join("fig-wd0.3.svg")).unwrap();
        let shapes = svg.matches("<polyline").count() + svg.matches("<polygon").count() + svg.matches("<path").count();
        assert!(shapes >= 4, "{shapes} paths in the SVG");
        for label in ["oracle 0.950", "random 0.200", "robust 0.700", "shifted 0.750", "constant 0.500"] {
            assert!(svg.contains(label), "reference label {label:?} missing");
        }
    }
}
