//! `training.png`: mean episode return, success rate and collision rate against
//! agent steps (the thesis's Figure 11), three panels; and the same panels with
//! several runs, one colour each ([`compare`], `trainer curves`).

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::FontStyle;

fn fonts() -> anyhow::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let reg = |style, bytes| {
            plotters::style::register_font("sans-serif", style, bytes)
                .map_err(|_| "invalid embedded DejaVu font".to_string())
        };
        reg(FontStyle::Normal, dejavu::sans::regular())?;
        reg(FontStyle::Bold, dejavu::sans::bold())
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

/// Draws the curve (rows of (agent steps, return, success, collision)) of `algo`.
pub fn training(path: &Path, curve: &[[f64; 4]], algo: &str, scenario: &str) -> anyhow::Result<()> {
    let colours = [
        RGBColor(30, 80, 220),
        RGBColor(0, 150, 0),
        RGBColor(214, 39, 40),
    ];
    draw(
        path,
        (900, 900),
        &format!("{algo} training on {scenario}"),
        |p| vec![(None, curve, colours[p])],
    )
}

/// One colour per run (tab10).
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Draws several runs' curves (label, rows of (agent steps, return, success,
/// collision)) on the same three panels, one colour per run, with a legend.
pub fn compare(path: &Path, runs: &[(String, Vec<[f64; 4]>)], title: &str) -> anyhow::Result<()> {
    draw(path, (1000, 1000), title, |_| {
        runs.iter()
            .enumerate()
            .map(|(k, (name, c))| {
                (
                    Some(name.as_str()),
                    c.as_slice(),
                    PALETTE[k % PALETTE.len()],
                )
            })
            .collect()
    })
}

/// A curve of one panel: its legend label (none: no legend), rows, colour.
type Series<'a> = (Option<&'a str>, &'a [[f64; 4]], RGBColor);

/// The three panels (return, success, collision vs agent steps) with the series
/// `series(panel)` gives each; the return panel's y range covers every series, the
/// rates' is [0, 1]. A legend is drawn on the first panel when the series are labelled.
fn draw<'a>(
    path: &Path,
    size: (u32, u32),
    title: &str,
    series: impl Fn(usize) -> Vec<Series<'a>>,
) -> anyhow::Result<()> {
    fonts()?;
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("drawing {}: {e}", path.display());
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 22).into_font())
        .map_err(|e| err(&e))?;
    let panels = root.split_evenly((3, 1));
    let labels = ["mean episode return", "success rate", "collision rate"];
    for (p, (area, label)) in panels.iter().zip(labels).enumerate() {
        let col = p + 1;
        let runs = series(p);
        let x_max = runs
            .iter()
            .filter_map(|(_, c, _)| c.last().map(|r| r[0]))
            .fold(1.0f64, f64::max);
        let (mut lo, mut hi) = if col == 1 {
            runs.iter()
                .flat_map(|(_, c, _)| c.iter())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| {
                    (a.min(r[col]), b.max(r[col]))
                })
        } else {
            (0.0, 1.0)
        };
        if !lo.is_finite() || !hi.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-9 {
            hi = lo + 1.0;
        }
        let pad = 0.05 * (hi - lo);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("agent steps (millions)")
            .x_label_formatter(&|x| {
                let d = if x_max >= 1e7 { 0 } else { 2 };
                format!("{:.*}", d, x / 1e6)
            })
            .y_label_formatter(&|y| format!("{y:.1}"))
            .y_desc(label)
            .label_style(("sans-serif", 14).into_font())
            .draw()
            .map_err(|e| err(&e))?;
        let mut labelled = false;
        for (name, curve, colour) in runs {
            let drawn = chart
                .draw_series(LineSeries::new(
                    curve.iter().map(|r| (r[0], r[col])),
                    colour.stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
            if let Some(name) = name {
                labelled = true;
                drawn.label(name).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            }
        }
        if p == 0 && labelled {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 14).into_font())
                .position(SeriesLabelPosition::LowerRight)
                .draw()
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
