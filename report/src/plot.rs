//! PNG plots (plotters, embedded DejaVu font): swarm trajectories (top and side
//! views with obstacles and corridor) and an event timeline.
//!
//! The font is embedded (the `dejavu` crate) and registered once with plotters'
//! `ab_glyph` backend, so no system font is needed.

use std::path::Path;
use std::sync::OnceLock;

use flock::episode::EpisodeResult;
use flock::metrics::EventKind;
use flock::scenario::Scenario;
use flock::world::Obstacle;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Drone colours (Tableau 10), cycled by drone id.
const PALETTE: [u32; 10] = [
    0x1f77b4, 0xff7f0e, 0x2ca02c, 0xd62728, 0x9467bd, 0x8c564b, 0xe377c2, 0x7f7f7f, 0xbcbd22,
    0x17becf,
];
const OBSTACLE: RGBColor = RGBColor(150, 150, 150);
const GREEN: RGBColor = RGBColor(0, 150, 0);
const ORANGE: RGBColor = RGBColor(255, 140, 0);
const BLUE: RGBColor = RGBColor(30, 80, 220);
const GREY: RGBColor = RGBColor(120, 120, 120);
/// A cumulative-count curve: label, colour, which events count.
type Counted = (&'static str, RGBColor, fn(&EventKind) -> bool);
/// Chart margin and label areas (px).
const MARGIN: u32 = 12;
const X_LABEL: u32 = 45;
const Y_LABEL: u32 = 60;

/// The colour of drone `i`.
fn colour(i: usize) -> RGBColor {
    let c = PALETTE[i % PALETTE.len()];
    RGBColor((c >> 16) as u8, (c >> 8) as u8, c as u8)
}

/// Registers the embedded DejaVu Sans under "sans-serif" (once).
fn fonts() -> anyhow::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let reg = |style, bytes| {
            plotters::style::register_font("sans-serif", style, bytes)
                .map_err(|_| "invalid embedded DejaVu font".to_string())
        };
        reg(FontStyle::Normal, dejavu::sans::regular())?;
        reg(FontStyle::Bold, dejavu::sans::bold())?;
        reg(FontStyle::Italic, dejavu::sans::oblique())?;
        reg(FontStyle::Oblique, dejavu::sans::oblique())
    })
    .clone()
    .map_err(anyhow::Error::msg)
}

/// Maps a plotters error to anyhow, naming the file.
fn ctx<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("drawing {}: {e}", path.display())
}

/// The figure title: what, scenario, controller, N, episode and its rates.
fn title(s: &Scenario, r: &EpisodeResult, controller: &str, what: &str) -> String {
    let (m, name) = (&r.metrics, &s.config.name);
    let (ok, hit) = (100.0 * m.success_rate, 100.0 * m.collision_rate);
    format!(
        "{what}: {name} / {controller} / N = {} / episode {} (seed {}) / success {ok:.0} %, collisions {hit:.0} %",
        m.agents, r.index, r.seed
    )
}

/// Axis tick label: whole numbers without decimals, others with one (or none if `int`).
fn tick(v: f64, int: bool) -> String {
    match (v - v.round()).abs() < 1e-6 {
        true => format!("{v:.0}"),
        false if int => String::new(),
        false => format!("{v:.1}"),
    }
}

/// A chart on `area` with its mesh drawn (x ticks metric, y ticks whole if `int_y`).
fn chart<'a, 'b>(
    area: &'a Area<'b>,
    path: &Path,
    (caption, xdesc, ydesc): (&str, &str, &str),
    xr: (f64, f64),
    yr: (f64, f64),
    int_y: bool,
) -> anyhow::Result<Chart<'a, 'b>> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 18))
        .margin(MARGIN)
        .x_label_area_size(X_LABEL)
        .y_label_area_size(Y_LABEL)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(ctx(path))?;
    let (fx, fy) = (|v: &f64| tick(*v, false), move |v: &f64| tick(*v, int_y));
    chart
        .configure_mesh()
        .x_desc(xdesc)
        .y_desc(ydesc)
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .light_line_style(BLACK.mix(0.04))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(ctx(path))?;
    Ok(chart)
}

/// A white figure with a title, split into the plots and a legend column on the right.
fn figure<'a>(path: &'a Path, size: (u32, u32), title: &str) -> anyhow::Result<[Area<'a>; 3]> {
    fonts()?;
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(ctx(path))?;
    let font = ("sans-serif", 22).into_font();
    let inner = root
        .margin(8, 0, 0, 0)
        .titled(title, font)
        .map_err(ctx(path))?;
    let (main, legend) = inner.split_horizontally(size.0 - 260);
    Ok([root, main, legend.margin(40, 0, 0, 0)])
}

/// A circle as a data-space polygon.
fn circle(cx: f64, cy: f64, r: f64) -> Vec<(f64, f64)> {
    (0..48)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 48.0;
            (cx + r * a.cos(), cy + r * a.sin())
        })
        .collect()
}

/// Per drone, the (x, y, z) polyline while flying (up to and including the stop sample).
fn paths(r: &EpisodeResult) -> Vec<Vec<[f64; 3]>> {
    let Some(t) = &r.trajectory else {
        return Vec::new();
    };
    let n = t.samples.first().map_or(0, Vec::len);
    (0..n)
        .map(|i| {
            let mut out = Vec::new();
            for (k, sample) in t.samples.iter().enumerate() {
                let fly = |k: usize| t.flying.get(k).and_then(|f| f.get(i)).copied();
                let now = fly(k).unwrap_or(false);
                let before = k > 0 && fly(k - 1).unwrap_or(false);
                if now || before {
                    if let Some(p) = sample.get(i) {
                        out.push([p[0] as f64, p[1] as f64, p[2] as f64]);
                    }
                }
                if !now && before {
                    break;
                }
            }
            out
        })
        .collect()
}

/// Horizontal bounds (xmin, xmax, ymin, ymax) of the world, paths and events.
fn bounds(r: &EpisodeResult, paths: &[Vec<[f64; 3]>]) -> (f64, f64, f64, f64) {
    let w = &r.world;
    let (c, g, gr) = (&w.corridor, w.goal, w.goal_radius_m);
    let mut pts = vec![(g.x - gr, g.y - gr), (g.x + gr, g.y + gr)];
    pts.extend(w.starts.iter().map(|p| (p.x, p.y)));
    if c.enabled {
        for s in &c.segments {
            let l = s.left_xy() * c.half_width_m;
            let walls = [s.a, s.b].map(|p| [(p.x + l.x, p.y + l.y), (p.x - l.x, p.y - l.y)]);
            pts.extend(walls.into_iter().flatten());
        }
    }
    for (lo, hi) in w.obstacles.iter().map(Obstacle::aabb) {
        pts.extend([(lo.x, lo.y), (hi.x, hi.y)]);
    }
    pts.extend(paths.iter().flatten().map(|p| (p[0], p[1])));
    pts.extend(
        r.events
            .iter()
            .map(|e| (e.position_enu[0], e.position_enu[1])),
    );
    let inf = f64::INFINITY;
    let b = pts
        .iter()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .fold((inf, -inf, inf, -inf), |b, p| {
            (b.0.min(p.0), b.1.max(p.0), b.2.min(p.1), b.3.max(p.1))
        });
    match b.0.is_finite() {
        true => (b.0 - 3.0, b.1 + 3.0, b.2 - 3.0, b.3 + 3.0),
        false => (-10.0, 10.0, -10.0, 10.0),
    }
}

/// Grows the shorter range so that one metre is the same on both axes (given the
/// plotting area in pixels).
fn equal_aspect(b: (f64, f64, f64, f64), w_px: f64, h_px: f64) -> (f64, f64, f64, f64) {
    let (dx, dy) = (b.1 - b.0, b.3 - b.2);
    let scale = (w_px / dx).min(h_px / dy);
    let (nx, ny) = (w_px / scale, h_px / scale);
    let (cx, cy) = ((b.0 + b.1) / 2.0, (b.2 + b.3) / 2.0);
    (cx - nx / 2.0, cx + nx / 2.0, cy - ny / 2.0, cy + ny / 2.0)
}

/// A legend column: one (marker, label) per row, drawn in pixel coordinates.
fn legend(area: &Area, entries: &[(Marker, String)], path: &Path) -> anyhow::Result<()> {
    let font = ("sans-serif", 17).into_font();
    for (k, (m, label)) in entries.iter().enumerate() {
        let y = 20 + 28 * k as i32;
        draw_marker(area, *m, (18, y)).map_err(ctx(path))?;
        area.draw_text(label, &font.color(&BLACK), (36, y - 9))
            .map_err(ctx(path))?;
    }
    Ok(())
}

/// Marker shapes used in plots and legends.
#[derive(Clone, Copy)]
enum Marker {
    Dot(RGBColor),
    Ring(RGBColor),
    X(RGBColor),
    Triangle(RGBColor),
    Square(RGBColor),
    HollowSquare(RGBColor),
    Diamond(RGBColor),
    HollowDiamond(RGBColor),
    Bar(RGBColor),
    Line(RGBColor, bool),
    Patch(RGBColor),
}

/// The marker for an event kind.
fn marker(k: &EventKind) -> Marker {
    match k {
        EventKind::Arrival => Marker::Dot(GREEN),
        EventKind::CollisionObstacle => Marker::X(RED),
        EventKind::CollisionDrone(_) => Marker::Triangle(RED),
        EventKind::CollisionGround => Marker::Square(RED),
        EventKind::CollisionCeiling => Marker::HollowSquare(RED),
        EventKind::LossOfSeparation(_) => Marker::Ring(ORANGE),
        EventKind::CorridorExit => Marker::Diamond(BLUE),
        EventKind::CorridorReentry => Marker::HollowDiamond(BLUE),
        EventKind::Timeout => Marker::Bar(GREY),
        EventKind::Failsafe => Marker::HollowSquare(MAGENTA),
        EventKind::AgentRejoined => Marker::Square(MAGENTA),
    }
}

/// Draws marker `m` centred at `at` (in the area's coordinates).
fn draw_marker<'b, C>(
    area: &DrawingArea<BitMapBackend<'b>, C>,
    m: Marker,
    at: C::From,
) -> Result<(), DrawingAreaErrorKind<<BitMapBackend<'b> as DrawingBackend>::ErrorType>>
where
    C: CoordTranslate,
{
    let e = EmptyElement::at(at);
    match m {
        Marker::Dot(c) => area.draw(&(e + Circle::new((0, 0), 5, c.filled()))),
        Marker::Ring(c) => area.draw(&(e + Circle::new((0, 0), 5, c.stroke_width(2)))),
        Marker::X(c) => area.draw(&(e + Cross::new((0, 0), 6, c.stroke_width(3)))),
        Marker::Triangle(c) => area.draw(&(e + TriangleMarker::new((0, 0), 7, c.filled()))),
        Marker::Square(c) => area.draw(&(e + Rectangle::new([(-5, -5), (5, 5)], c.filled()))),
        Marker::HollowSquare(c) => {
            area.draw(&(e + Rectangle::new([(-5, -5), (5, 5)], c.stroke_width(2))))
        }
        Marker::Diamond(c) => {
            let pts = vec![(0, -7), (7, 0), (0, 7), (-7, 0)];
            area.draw(&(e + Polygon::new(pts, c.filled())))
        }
        Marker::HollowDiamond(c) => {
            let pts = vec![(0, -7), (7, 0), (0, 7), (-7, 0), (0, -7)];
            area.draw(&(e + PathElement::new(pts, c.stroke_width(2))))
        }
        Marker::Bar(c) => area.draw(&(e + Rectangle::new([(-2, -8), (2, 8)], c.filled()))),
        Marker::Line(c, dashed) => {
            let (a, b) = if dashed { (-5, 2) } else { (9, 9) };
            let seg = |x0, x1| PathElement::new(vec![(x0, 0), (x1, 0)], c.stroke_width(2));
            area.draw(&(e + seg(-12, a) + seg(b, 9)))
        }
        Marker::Patch(c) => {
            area.draw(&(e + Rectangle::new([(-9, -6), (9, 6)], c.mix(0.6).filled())))
        }
    }
}

/// One panel of the trajectory figure: the top view (x-y) or the side view (x-z).
#[allow(clippy::too_many_arguments)]
fn view(
    area: &Area,
    path: &Path,
    r: &EpisodeResult,
    tracks: &[Vec<[f64; 3]>],
    top: bool,
    xr: (f64, f64),
    yr: (f64, f64),
) -> anyhow::Result<()> {
    let (w, c) = (&r.world, &r.world.corridor);
    let proj = |p: [f64; 3]| (p[0], if top { p[1] } else { p[2] });
    let labels = match top {
        true => ("top view", "x east (m)", "y north (m)"),
        false => ("side view", "x east (m)", "z up (m)"),
    };
    let mut chart = chart(area, path, labels, xr, yr, false)?;
    // Obstacles: filled footprints from above; full height, so light x bands from the side.
    chart
        .draw_series(w.obstacles.iter().map(|o| match (*o, top) {
            (Obstacle::Cylinder { center, radius }, true) => {
                Polygon::new(circle(center.x, center.y, radius), OBSTACLE.filled())
            }
            (Obstacle::Box { center: m, half: h }, true) => Polygon::new(
                vec![
                    (m.x - h.x, m.y - h.y),
                    (m.x + h.x, m.y - h.y),
                    (m.x + h.x, m.y + h.y),
                    (m.x - h.x, m.y + h.y),
                ],
                OBSTACLE.filled(),
            ),
            (o, false) => {
                let (lo, hi) = o.aabb();
                let pts = vec![
                    (lo.x, 0.0),
                    (hi.x, 0.0),
                    (hi.x, w.ceiling_m),
                    (lo.x, w.ceiling_m),
                ];
                Polygon::new(pts, OBSTACLE.mix(0.18).filled())
            }
        }))
        .map_err(ctx(path))?;
    if !top {
        for z in [0.0, w.ceiling_m] {
            let pts = [(xr.0, z), (xr.1, z)];
            chart
                .draw_series(LineSeries::new(pts, BLACK.stroke_width(2)))
                .map_err(ctx(path))?;
        }
    }
    if c.enabled {
        // Each segment's walls (a polyline corridor: the segments' tubes overlap on the
        // inside of a bend and leave a corner on the outside, joined round in the model).
        for s in &c.segments {
            for side in [-1.0, 1.0] {
                let pts = if top {
                    let l = s.left_xy() * (side * c.half_width_m);
                    [(s.a.x + l.x, s.a.y + l.y), (s.b.x + l.x, s.b.y + l.y)]
                } else {
                    let dz = side * c.half_height_m;
                    [(s.a.x, s.a.z + dz), (s.b.x, s.b.z + dz)]
                };
                chart
                    .draw_series(DashedLineSeries::new(pts, 10, 6, BLACK.stroke_width(2)))
                    .map_err(ctx(path))?;
            }
        }
    }
    let (gx, gy) = proj([w.goal.x, w.goal.y, w.goal.z]);
    let mut goal = circle(gx, gy, w.goal_radius_m);
    chart
        .draw_series([Polygon::new(goal.clone(), GREEN.mix(0.15).filled())])
        .map_err(ctx(path))?;
    goal.extend(goal.first().copied());
    chart
        .draw_series([PathElement::new(goal, GREEN.stroke_width(2))])
        .map_err(ctx(path))?;
    for (i, t) in tracks.iter().enumerate() {
        let style = colour(i).stroke_width(2);
        chart
            .draw_series(LineSeries::new(t.iter().map(|p| proj(*p)), style))
            .map_err(ctx(path))?;
    }
    let starts = w.starts.iter().map(|p| proj([p.x, p.y, p.z]));
    chart
        .draw_series(starts.map(|p| TriangleMarker::new(p, 6, BLACK.filled())))
        .map_err(ctx(path))?;
    for e in &r.events {
        let m = match e.kind {
            EventKind::Arrival => Marker::Dot(GREEN),
            k if k.is_collision() => Marker::X(RED),
            _ => continue,
        };
        draw_marker(chart.plotting_area(), m, proj(e.position_enu)).map_err(ctx(path))?;
    }
    Ok(())
}

/// Swarm trajectories (thesis Figure 12 equivalent).
pub fn trajectories(
    path: &Path,
    s: &Scenario,
    r: &EpisodeResult,
    controller: &str,
) -> anyhow::Result<()> {
    let title = title(s, r, controller, "Trajectories");
    let [root, main, legend_area] = figure(path, (1600, 1000), &title)?;
    let (top, side) = main.split_vertically(560);
    let tracks = paths(r);
    // Top view with equal aspect (one metre the same on both axes).
    let (tw, th) = top.dim_in_pixel();
    let b = equal_aspect(
        bounds(r, &tracks),
        f64::from(tw.saturating_sub(Y_LABEL + 2 * MARGIN).max(1)),
        f64::from(th.saturating_sub(X_LABEL + 2 * MARGIN + 28).max(1)),
    );
    view(&top, path, r, &tracks, true, (b.0, b.1), (b.2, b.3))?;
    let zmax = r.world.ceiling_m.max(1.0) * 1.05;
    view(&side, path, r, &tracks, false, (b.0, b.1), (-0.5, zmax))?;

    let mut entries = vec![
        (Marker::Triangle(BLACK), "start".to_string()),
        (Marker::Ring(GREEN), "goal region".into()),
        (Marker::Patch(OBSTACLE), "obstacle".into()),
        (Marker::Line(BLACK, true), "corridor".into()),
        (Marker::Line(BLACK, false), "ground / ceiling".into()),
        (Marker::Dot(GREEN), "arrival".into()),
        (Marker::X(RED), "collision".into()),
    ];
    let line = |i| Marker::Line(colour(i), false);
    if r.trajectory.is_none() {
        entries.push((Marker::Line(GREY, false), "(no trajectory)".into()));
    } else if tracks.len() <= 12 {
        entries.extend((0..tracks.len()).map(|i| (line(i), format!("drone {i}"))));
    } else {
        entries.push((line(0), "drone paths".into()));
        entries.push((line(1), "(colour by id, cycled)".into()));
    }
    legend(&legend_area, &entries, path)?;
    root.present().map_err(ctx(path))
}

/// Event timeline (thesis Figure 13 equivalent).
pub fn events(
    path: &Path,
    s: &Scenario,
    r: &EpisodeResult,
    controller: &str,
) -> anyhow::Result<()> {
    let title = title(s, r, controller, "Events");
    let [root, main, legend_area] = figure(path, (1600, 800), &title)?;
    let (top, bottom) = main.split_vertically(450);
    let dt = s.control_dt_s();
    let n = r.metrics.agents.max(r.world.starts.len()).max(1);
    let last_event = r.events.iter().map(|e| e.tick).max().unwrap_or(0);
    let t_end = (r.metrics.ticks.max(last_event) as f64 * dt).max(1.0);
    let xr = (0.0, t_end * 1.02);

    let labels = ("event log", "time (s)", "drone id");
    let timeline = chart(&top, path, labels, xr, (-0.6, n as f64 - 0.4), true)?;
    for e in &r.events {
        let at = (e.tick as f64 * dt, e.agent as f64);
        draw_marker(timeline.plotting_area(), marker(&e.kind), at).map_err(ctx(path))?;
    }

    // Cumulative counts (step curves).
    let series: [Counted; 3] = [
        ("arrivals", GREEN, |k| matches!(k, EventKind::Arrival)),
        ("collisions", RED, EventKind::is_collision),
        ("losses of separation", ORANGE, |k| {
            matches!(k, EventKind::LossOfSeparation(_))
        }),
    ];
    let curves: Vec<Vec<(f64, f64)>> = series
        .iter()
        .map(|(_, _, f)| {
            let mut pts = vec![(0.0, 0.0)];
            for (c, e) in r.events.iter().filter(|e| f(&e.kind)).enumerate() {
                let t = e.tick as f64 * dt;
                pts.extend([(t, c as f64), (t, c as f64 + 1.0)]);
            }
            pts.push((t_end, pts.last().map_or(0.0, |p| p.1)));
            pts
        })
        .collect();
    let ymax = curves.iter().flatten().map(|p| p.1).fold(1.0, f64::max);
    let labels = ("cumulative counts", "time (s)", "count");
    let mut counts = chart(&bottom, path, labels, xr, (0.0, ymax * 1.1), true)?;
    let mut cumulative = Vec::new();
    for ((label, col, _), pts) in series.iter().zip(curves) {
        let last = pts.last().map_or(0.0, |p| p.1);
        cumulative.push((Marker::Line(*col, false), format!("{label} ({last:.0})")));
        counts
            .draw_series(LineSeries::new(pts, col.stroke_width(3)))
            .map_err(ctx(path))?;
    }

    // Legends: timeline markers with counts, then the cumulative curves.
    use EventKind as K;
    let kinds = [
        K::Arrival,
        K::CollisionObstacle,
        K::CollisionDrone(0),
        K::CollisionGround,
        K::CollisionCeiling,
        K::LossOfSeparation(0),
        K::CorridorExit,
        K::CorridorReentry,
        K::Timeout,
        K::Failsafe,
        K::AgentRejoined,
    ];
    let entries: Vec<(Marker, String)> = kinds
        .iter()
        .map(|k| {
            let count = r
                .events
                .iter()
                .filter(|e| e.kind.name() == k.name())
                .count();
            (
                marker(k),
                format!("{} ({count})", k.name().replace('_', " ")),
            )
        })
        .collect();
    let (upper, lower) = legend_area.split_vertically(410);
    legend(&upper, &entries, path)?;
    legend(&lower, &cumulative, path)?;
    root.present().map_err(ctx(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_with_and_without_trajectory() -> anyhow::Result<()> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let s = Scenario::load(&root.join("configs/scenarios/demo.toml"))?;
        let dir = std::env::temp_dir().join(format!("starling-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        for record in [Some(5), None] {
            let mut c = flock::controllers::by_name("reynolds", &s)?;
            let r = flock::episode::run(&s, c.as_mut(), 0, 1, record);
            let (t, e) = (dir.join("t.png"), dir.join("e.png"));
            trajectories(&t, &s, &r, "reynolds")?;
            events(&e, &s, &r, "reynolds")?;
            assert!(std::fs::metadata(&t)?.len() > 10_000);
            assert!(std::fs::metadata(&e)?.len() > 10_000);
        }
        std::fs::remove_dir_all(&dir)?;
        Ok(())
    }
}
