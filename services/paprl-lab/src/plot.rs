//! Learning-curve plots, PNG and SVG from the same drawing code (`plotters`): the moving-average
//! reward against episodes, one line per method (the mean over seeds) with a band (the 95 %
//! bootstrap interval over seeds), references as dashed lines (over the whole run, or over the
//! phase they were measured on), vertical markers where objects join or leave, the legend in a
//! panel of its own beside the chart (never over a curve) and a caption saying what the lines
//! and bands are. Text uses DejaVu Sans compiled into the binary (no system fonts needed).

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
    /// Under the chart: what the lines and bands are.
    pub caption: String,
    pub series: Vec<Series>,
    pub references: Vec<Reference>,
    /// Vertical markers: (episode, label).
    pub markers: Vec<(u64, String)>,
    /// Episodes in the series' moving average, for the axis label.
    pub smoothing: usize,
}

/// A horizontal reference line.
pub struct Reference {
    pub label: String,
    pub value: f64,
    /// Which of the reference colours (the same for one reference across phases).
    pub colour: usize,
    /// The episodes `[from, to)` it holds for (a phase); `None`: the whole run.
    pub span: Option<(u64, u64)>,
}

impl Reference {
    pub fn whole(label: impl Into<String>, value: f64, colour: usize) -> Reference {
        Reference { label: label.into(), value, colour, span: None }
    }
}

/// Image size in pixels, and the legend panel's width within it.
const SIZE: (u32, u32) = (1100, 620);
const LEGEND_W: u32 = 230;
const CAPTION_H: u32 = 26;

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

/// Oracle black, random grey, robust oracle blue, start-shifted oracle purple, best constant rust.
pub const REFERENCE_COLOURS: [RGBColor; 5] =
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
    let (body, caption) = root.split_vertically(SIZE.1 - CAPTION_H);
    let (plot_area, legend) = body.split_horizontally(SIZE.0 - LEGEND_W);
    let bands: Vec<Vec<(f64, f64, f64, f64)>> = fig.series.iter().map(|s| band(&s.per_seed)).collect();
    let x_max = bands.iter().flat_map(|b| b.last().map(|p| p.0)).fold(1.0, f64::max);
    // A long title (a preset's description) is set smaller rather than cut at the edges.
    let width = plot_area.dim_in_pixel().0.saturating_sub(24);
    let title_size = (12..=20)
        .rev()
        .find(|&px| {
            plot_area
                .estimate_text_size(&fig.title, &("sans-serif", px).into_text_style(&plot_area))
                .is_ok_and(|(w, _)| w <= width)
        })
        .unwrap_or(12);
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(&fig.title, ("sans-serif", title_size))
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
        // A light grid: it guides the eye without competing with the curves.
        .bold_line_style(BLACK.mix(0.10))
        .light_line_style(BLACK.mix(0.03))
        .draw()
        .map_err(plot_err)?;
    for (i, b) in bands.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        let upper: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.3)).collect();
        let lower: Vec<(f64, f64)> = b.iter().rev().map(|p| (p.0, p.2)).collect();
        chart
            .draw_series(std::iter::once(Polygon::new([upper, lower].concat(), c.mix(0.18).filled())))
            .map_err(plot_err)?;
        chart.draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), c.stroke_width(2))).map_err(plot_err)?;
    }
    for (i, r) in fig.references.iter().enumerate() {
        let c = REFERENCE_COLOURS[r.colour.min(REFERENCE_COLOURS.len() - 1)];
        let (from, to) = r.span.map_or((0.0, x_max), |(a, b)| (a as f64, (b as f64).min(x_max)));
        // The k-th reference of a span writes its value a step further along it, so that close
        // lines keep their numbers apart.
        let k = fig.references[..i].iter().filter(|q| q.span == r.span).count() as f64;
        // Dashes of a fixed length on the page, whatever the span.
        let dash = x_max / 80.0;
        let mut x = from;
        while x < to {
            let e = (x + dash).min(to);
            chart.draw_series(LineSeries::new([(x, r.value), (e, r.value)], c.stroke_width(1))).map_err(plot_err)?;
            x += 2.0 * dash;
        }
        // A phase's value is written at its start (the legend names the line once).
        if r.span.is_some() {
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{:.3}", r.value),
                    (from + (to - from) * (0.02 + 0.17 * k), r.value + 0.012),
                    ("sans-serif", 11).into_font().color(&c),
                )))
                .map_err(plot_err)?;
        }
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
    // The legend, in its own panel: the methods, then each reference once.
    let mut y = 50;
    let font = ("sans-serif", 13).into_font();
    for (i, s) in fig.series.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        legend.draw(&PathElement::new(vec![(6, y), (30, y)], c.stroke_width(3))).map_err(plot_err)?;
        legend.draw(&Text::new(s.label.clone(), (36, y - 7), font.clone())).map_err(plot_err)?;
        y += 22;
    }
    y += 8;
    let mut named: Vec<&str> = Vec::new();
    for r in &fig.references {
        if named.contains(&r.label.as_str()) {
            continue;
        }
        named.push(&r.label);
        let c = REFERENCE_COLOURS[r.colour.min(REFERENCE_COLOURS.len() - 1)];
        for k in 0..3 {
            let x0 = 6 + 9 * k;
            legend.draw(&PathElement::new(vec![(x0, y), (x0 + 5, y)], c.stroke_width(1))).map_err(plot_err)?;
        }
        let text = if r.span.is_some() { r.label.clone() } else { format!("{} {:.3}", r.label, r.value) };
        // Long labels wrap at a word so that the panel stays narrow.
        let mut lines = vec![String::new()];
        for w in text.split(' ') {
            let last = lines.last_mut().expect("one line at least");
            if !last.is_empty() && last.len() + 1 + w.len() > 26 {
                lines.push(w.to_string());
            } else {
                if !last.is_empty() {
                    last.push(' ');
                }
                last.push_str(w);
            }
        }
        for (k, l) in lines.iter().enumerate() {
            legend
                .draw(&Text::new(l.clone(), (36, y - 7 + 15 * k as i32), font.clone().color(&c)))
                .map_err(plot_err)?;
        }
        y += 8 + 15 * lines.len() as i32;
    }
    caption
        .draw(&Text::new(fig.caption.clone(), (14, 4), ("sans-serif", 13).into_font().color(&RGBColor(70, 70, 70))))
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
        let root = BitMapBackend::new(&png, SIZE).into_drawing_area();
        draw(&root, fig)?;
    }
    {
        let root = SVGBackend::new(&svg, SIZE).into_drawing_area();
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
            caption: "lines: the mean over seeds".into(),
            series: vec![
                Series { label: "a".into(), per_seed: vec![curve(0.9), curve(0.8), curve(0.7)] },
                Series { label: "b".into(), per_seed: vec![curve(0.3), curve(0.4)] },
            ],
            // As many references as an experiment draws: each line is drawn and labelled.
            references: vec![
                Reference::whole("oracle", 0.95, 0),
                Reference::whole("random", 0.2, 1),
                Reference::whole("robust", 0.7, 2),
                Reference::whole("shifted", 0.75, 3),
                Reference::whole("constant", 0.5, 4),
                // A reference of one phase: its value is written at the phase's start.
                Reference { label: "phase oracle".into(), value: 0.6, colour: 0, span: Some((500, 1000)) },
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
        for label in [
            "oracle 0.950",
            "random 0.200",
            "robust 0.700",
            "shifted 0.750",
            "constant 0.500",
            "0.600",
            "phase oracle",
            "lines: the mean over seeds",
        ] {
            assert!(svg.contains(label), "reference label {label:?} missing");
        }
    }
}
