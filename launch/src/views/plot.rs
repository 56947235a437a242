//! `ckbot plot [--run-dir DIR] [--out FILE.svg]`: one SVG of a run, three panels on one sim
//! time axis:
//!
//! 1. joint angles (degrees) per module, from the position reports (0x2yy) in the recordings;
//! 2. a timeline row per process: decisions (log events carrying a `decision` field, coloured
//!    bars labelled with the value), servo goals (ticks), and fault windows shaded (kill until
//!    restart, pause until resume; a restart is a vertical bar);
//! 3. bus traffic, frames per second by message class, per bus;
//! 4. for a self-reassembly run (chapter 5), the floor seen from above, metres on both axes
//!    at equal scale: each cluster's path from the world's truth (one colour per cluster,
//!    legend by role) from the last kick (or the start) to the end, the kick marked where
//!    each cluster was, each dock since then at the midpoint of its two clusters (the faces
//!    touch there, a cluster length apart from either centre) labelled with its time and
//!    faces (`0xa1:3-0xb2:5 at 31.2s`, a dock that came apart in grey), and a triangle where
//!    a cluster was each time its controller went to `approaching` (its camera saw its
//!    target);
//! 5. for a robot with a submodule controller, the last discovered shape as a graph
//!    ([`super::shape`]).

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::PathBuf;

use bus::ProcessName;
use clap::Args;
use plotters::prelude::*;

use super::shape::Recognition;
use crate::rundir::RunDir;

#[derive(Args, Debug, Clone)]
pub struct PlotArgs {
    /// Run folder (default: the newest under runs/).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Where to write the SVG (default <run>/plot.svg).
    #[arg(long, value_name = "FILE.svg")]
    pub out: Option<PathBuf>,
    /// Print a JSON object {"out", "modules", "position_reports", "decisions", "faults"}.
    #[arg(long)]
    pub json: bool,
}

/// What the plot shows, gathered from the run folder.
#[derive(Default, Debug)]
pub struct PlotData {
    pub end_s: f64,
    /// node -> (sim s, degrees)
    pub angles: BTreeMap<u8, Vec<(f64, f64)>>,
    /// timeline rows (process names), modules first
    pub rows: Vec<String>,
    /// process -> (sim s, decision text)
    pub decisions: BTreeMap<String, Vec<(f64, String)>>,
    /// process -> sim s of servo goals
    pub goals: BTreeMap<String, Vec<f64>>,
    pub windows: Vec<super::faults::Window>,
    /// (bus, class) -> frames/s, a step line (two points per bin)
    pub traffic: BTreeMap<(String, &'static str), Vec<(f64, f64)>>,
    pub bin_s: f64,
    /// The last discovery of the robot's controller, if the run has one.
    pub shape: Option<super::shape::ShapeData>,
    /// The SAE floor, for a self-reassembly run.
    pub floor: Option<FloorData>,
}

/// A cluster's role name and its floor path, `(sim s, x, y)` in time order.
pub type FloorPath = (String, Vec<(f64, f64, f64)>);

/// The floor panel of a self-reassembly run: everything in metres and sim seconds.
#[derive(Default, Debug)]
pub struct FloorData {
    /// Where the paths start: the last kick, else 0.
    pub from_s: f64,
    /// Per cluster: its role's name and its path `(sim s, x, y)` from `from_s`.
    pub paths: BTreeMap<u8, FloorPath>,
    /// The last kick: sim seconds and strength.
    pub kick: Option<(f64, f64)>,
    /// Docks made since `from_s`.
    pub docks: Vec<FloorDock>,
    /// `(cluster, sim s)`: each time a controller went to `approaching` since `from_s`.
    pub sightings: Vec<(u8, f64)>,
}

#[derive(Debug, Clone)]
pub struct FloorDock {
    pub sim_s: f64,
    /// `0xa1:3-0xb2:5`.
    pub faces: String,
    pub clusters: (u8, u8),
    pub ended: bool,
}

impl FloorData {
    /// From the world's truth and each controller's SAE events (`None`: no path recorded).
    pub fn from_truth(
        truth: &bus::sae::SaeTruth,
        events: &BTreeMap<u8, Vec<serde_json::Value>>,
    ) -> Option<FloorData> {
        if truth.path.is_empty() {
            return None;
        }
        let kick = truth
            .kicks
            .iter()
            .copied()
            .max_by(|a, b| a.0.total_cmp(&b.0));
        let from_s = kick.map_or(0.0, |k| k.0);
        let mut paths: BTreeMap<u8, FloorPath> = BTreeMap::new();
        for c in &truth.clusters {
            paths.insert(c.index, (c.role.name().to_string(), Vec::new()));
        }
        for p in &truth.path {
            // The sample at (or just before) the kick starts the path where the kick hit.
            paths
                .entry(p.cluster)
                .or_insert_with(|| {
                    let role = bus::sae::Role::of_index(p.cluster)
                        .map(|r| r.name().to_string())
                        .unwrap_or_else(|| format!("cluster {}", p.cluster));
                    (role, Vec::new())
                })
                .1
                .push((p.sim_s, p.x, p.y));
        }
        for (_, pts) in paths.values_mut() {
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let first = pts.iter().rposition(|p| p.0 <= from_s).unwrap_or(0);
            pts.drain(..first);
        }
        let docks = truth
            .docks
            .iter()
            .filter(|d| d.sim_s >= from_s)
            .map(|d| FloorDock {
                sim_s: d.sim_s,
                faces: super::top::dock_faces(d),
                clusters: d.clusters,
                ended: d.ended_s.is_some(),
            })
            .collect();
        let mut sightings = Vec::new();
        for (c, list) in events {
            for e in list {
                let s = |k: &str| e.get(k).and_then(|v| v.as_str());
                if s("event") == Some("phase")
                    && s("to") == Some("approaching")
                    && let Some(t) = e.get("sim_s").and_then(|v| v.as_f64())
                    && t >= from_s
                {
                    sightings.push((*c, t));
                }
            }
        }
        Some(FloorData {
            from_s,
            paths,
            kick,
            docks,
            sightings,
        })
    }

    /// Where cluster `c` was at `t` (linear between path samples, held at the ends).
    pub fn at(&self, c: u8, t: f64) -> Option<(f64, f64)> {
        let pts = &self.paths.get(&c)?.1;
        let i = pts.partition_point(|p| p.0 <= t);
        match (i.checked_sub(1).map(|j| pts[j]), pts.get(i)) {
            (Some(a), Some(b)) if b.0 > a.0 => {
                let f = (t - a.0) / (b.0 - a.0);
                Some((a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2)))
            }
            (Some(a), _) => Some((a.1, a.2)),
            (None, Some(b)) => Some((b.1, b.2)),
            (None, None) => None,
        }
    }

    /// The x and y ranges of everything drawn, with a margin, widened so that one metre is
    /// as many pixels on both axes of a `w` x `h` plotting area.
    fn ranges(&self, w: u32, h: u32) -> ((f64, f64), (f64, f64)) {
        let pts = self.paths.values().flat_map(|(_, p)| p.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in pts {
            x0 = x0.min(p.1);
            x1 = x1.max(p.1);
            y0 = y0.min(p.2);
            y1 = y1.max(p.2);
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
        }
        let pad = 0.15 * (x1 - x0).max(y1 - y0).max(0.2);
        let (mut x0, mut x1, mut y0, mut y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
        let per_px = ((x1 - x0) / w as f64).max((y1 - y0) / h as f64);
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let (hw, hh) = (per_px * w as f64 / 2.0, per_px * h as f64 / 2.0);
        (x0, x1, y0, y1) = (cx - hw, cx + hw, cy - hh, cy + hh);
        ((x0, x1), (y0, y1))
    }
}

const FINE_S: f64 = 0.1;

fn class_label(id: u16) -> &'static str {
    match bus::catalog::class_of(id) {
        bus::catalog::class::HEARTBEAT => "heartbeat 0x7yy",
        bus::catalog::class::SENSOR => "sensor 0x2yy",
        bus::catalog::class::COMMAND => "command 0x1yy",
        bus::catalog::class::IR_RELAY => "ir relay 0x3yy",
        bus::catalog::class::NMT => "nmt 0x0yy",
        _ => "other",
    }
}

pub fn gather(dir: &RunDir) -> Result<PlotData, String> {
    let clock = dir.clock().map_err(|e| format!("ckbot plot: {e}"))?;
    let mut d = PlotData::default();
    let summary = dir.summary().ok();
    let summary_end = summary.as_ref().map(|s| s.sim_seconds);
    let mut end: f64 = summary_end.unwrap_or(0.0);
    let mut counts: BTreeMap<(String, &'static str), BTreeMap<u64, u64>> = BTreeMap::new();
    for (bus_name, path) in dir.bus_logs() {
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        for line in text.lines() {
            let Ok((ts, _, frame)) = bus::candump::parse_line(line) else {
                continue;
            };
            let t = super::sim_of_candump(&clock, ts);
            end = end.max(t);
            *counts
                .entry((bus_name.clone(), class_label(frame.id())))
                .or_default()
                .entry((t / FINE_S) as u64)
                .or_insert(0) += 1;
            if let Ok(bus::catalog::Message::PositionReport { node, centideg }) =
                bus::catalog::Message::from_frame(&frame)
            {
                d.angles
                    .entry(node)
                    .or_default()
                    .push((t, centideg as f64 / 100.0));
            }
        }
    }
    // Counted in 0.1 s bins, shown in bins of at least one heartbeat period (1 s), so 1 Hz
    // heartbeats read as a flat rate, not a saw.
    let bin_s = (end / 150.0).max(1.0);
    d.bin_s = bin_s;
    for (key, fine) in counts {
        let mut coarse: BTreeMap<u64, u64> = BTreeMap::new();
        for (b, n) in fine {
            *coarse
                .entry(((b as f64 * FINE_S + FINE_S / 2.0) / bin_s) as u64)
                .or_insert(0) += n;
        }
        let last = (end / bin_s) as u64;
        let mut pts = Vec::new();
        for b in 0..=last {
            let rate = coarse.get(&b).copied().unwrap_or(0) as f64 / bin_s;
            let t1 = ((b + 1) as f64 * bin_s).min(end.max(b as f64 * bin_s));
            pts.push((b as f64 * bin_s, rate));
            pts.push((t1, rate));
        }
        d.traffic.insert(key, pts);
    }
    let mut names: Vec<ProcessName> = dir.processes().map(|p| p.names()).unwrap_or_default();
    for node in d.angles.keys() {
        let name = ProcessName::module(*node);
        if !names.contains(&name) {
            names.push(name);
        }
    }
    // Modules first (in id order), then the others by name (controller, wires, world).
    names.sort_by_key(|n| (n.module_addr().is_none(), n.to_string()));
    let rows: Vec<String> = names.iter().map(ToString::to_string).collect();
    for l in super::read_all_logs(dir) {
        let Some(t) = l.sim_s() else { continue };
        if let Some(dec) = l.fields.get("decision").filter(|v| !v.is_null()) {
            let text = dec
                .as_str()
                .map(str::to_string)
                .unwrap_or_else(|| dec.to_string());
            d.decisions
                .entry(l.name.clone())
                .or_default()
                .push((t, text));
        } else if l.message() == "servo goal" {
            d.goals.entry(l.name.clone()).or_default().push(t);
        }
        // A finished run ends at its summary's sim time (plus the frames of the stop);
        // shutdown lines after that do not stretch the axis.
        if summary_end.is_none() {
            end = end.max(t);
        }
    }
    let faults = dir.faults();
    for f in &faults {
        end = end.max(f.sim_s);
    }
    d.windows = super::faults::windows(&faults);
    // The controller's discoveries: from the summary of a finished run, else its stats.
    let entries = summary
        .map(|s| s.recognition)
        .filter(|e| !e.is_empty())
        .map(serde_json::Value::from)
        .or_else(|| {
            dir.stats(ProcessName::Submodule(0))
                .ok()
                .and_then(|s| serde_json::to_value(&s.submodule()?.recognition).ok())
        });
    d.shape = super::shape::ShapeData::from_entries(&Recognition::list(entries.as_ref()));
    // The SAE floor: the world's truth and each controller's phase changes.
    if let Some(world) = dir.stats(ProcessName::World).ok()
        && let Some(sae) = world.world().and_then(|w| w.sae.as_ref())
    {
        let mut events = BTreeMap::new();
        for c in &sae.truth.clusters {
            if let Some(ctl) = dir
                .stats(ProcessName::Submodule(c.index))
                .ok()
                .and_then(|s| s.submodule()?.sae.clone())
            {
                events.insert(c.index, ctl.events);
            }
        }
        d.floor = FloorData::from_truth(&sae.truth, &events);
    }
    d.rows = rows;
    d.end_s = end.max(1.0);
    Ok(d)
}

fn module_colour(i: usize) -> RGBColor {
    // Distinct, print-safe colours; Palette99 for more than twelve.
    const C: [RGBColor; 12] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
        RGBColor(0, 0, 128),
        RGBColor(128, 0, 0),
    ];
    if i < C.len() {
        C[i]
    } else {
        let c = Palette99::pick(i).to_rgba();
        RGBColor(c.0, c.1, c.2)
    }
}

/// Decision colours: greens, blues and purples, never the reds and oranges of faults.
fn decision_colour(i: usize) -> RGBColor {
    const C: [RGBColor; 6] = [
        RGBColor(44, 160, 44),
        RGBColor(31, 119, 180),
        RGBColor(148, 103, 189),
        RGBColor(23, 190, 207),
        RGBColor(140, 86, 75),
        RGBColor(188, 189, 34),
    ];
    C[i % C.len()]
}

fn fault_colour(kind: &str) -> RGBColor {
    match kind {
        "kill" => RGBColor(220, 50, 47),
        "pause" | "stop" => RGBColor(230, 160, 0),
        "restart" => RGBColor(40, 40, 40),
        _ => RGBColor(150, 80, 200),
    }
}

type DrawResult<T> = Result<T, Box<dyn std::error::Error>>;

fn draw(d: &PlotData, out: &std::path::Path) -> DrawResult<()> {
    const W: u32 = 1500;
    let row_h = 26u32;
    let angles_h = 420u32;
    let timeline_h = 90 + row_h * d.rows.len().max(1) as u32;
    let traffic_h = 320u32;
    let shape_h = if d.shape.is_some() { 380u32 } else { 0 };
    let floor_h = if d.floor.is_some() { FLOOR_H } else { 0 };
    let root = SVGBackend::new(
        out,
        (
            W,
            angles_h + timeline_h + traffic_h + floor_h + shape_h + 40,
        ),
    )
    .into_drawing_area();
    root.fill(&WHITE)?;
    let (title, rest) = root.split_vertically(40);
    title.draw(&Text::new(
        "ckbot run: joint angles, decisions and faults, bus traffic (x: sim seconds)",
        (20, 10),
        ("sans-serif", 22).into_font().style(FontStyle::Bold),
    ))?;
    let (top, rest) = rest.split_vertically(angles_h);
    let (mid, rest) = rest.split_vertically(timeline_h);
    let (bottom, rest) = rest.split_vertically(traffic_h);
    let (floor_area, shape_area) = rest.split_vertically(floor_h);
    if let Some(f) = &d.floor {
        draw_floor(&floor_area, f, d.end_s)?;
    }
    if let Some(s) = &d.shape {
        super::shape::draw(&shape_area, s)?;
    }
    let legend_w = 200;
    let label_font = ("sans-serif", 14).into_font();

    // 1. Joint angles.
    let (plot_area, legend_area) = top.split_horizontally(W - legend_w);
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(
            "Joint angles per module (position reports 0x2yy)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..d.end_s, -95f64..95f64)?;
    chart
        .configure_mesh()
        .x_desc("sim time (s)")
        .y_desc("angle (degrees)")
        .label_style(("sans-serif", 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    let nodes: Vec<u8> = d.angles.keys().copied().collect();
    for (i, node) in nodes.iter().enumerate() {
        let pts = &d.angles[node];
        let colour = module_colour(i);
        // Hold each reported angle until the next report (a servo holds its position).
        let mut stepped = Vec::with_capacity(pts.len() * 2 + 1);
        for (j, (t, a)) in pts.iter().enumerate() {
            if j > 0 {
                stepped.push((*t, pts[j - 1].1));
            }
            stepped.push((*t, *a));
        }
        if let Some((_, a)) = pts.last() {
            stepped.push((d.end_s, *a));
        }
        chart.draw_series(LineSeries::new(stepped, colour.stroke_width(2)))?;
        chart.draw_series(
            pts.iter()
                .map(|(t, a)| Circle::new((*t, *a), 2, colour.filled())),
        )?;
    }
    if nodes.is_empty() {
        chart.draw_series(std::iter::once(Text::new(
            "no position reports recorded (servos never moved)",
            (d.end_s * 0.3, 0.0),
            label_font.clone(),
        )))?;
    }
    for (i, node) in nodes.iter().enumerate() {
        let y = 40 + i as i32 * 20;
        let colour = module_colour(i);
        legend_area.draw(&PathElement::new(
            vec![(8, y), (36, y)],
            colour.stroke_width(3),
        ))?;
        legend_area.draw(&Text::new(
            format!("m{node:02x}"),
            (44, y - 7),
            label_font.clone(),
        ))?;
    }

    // 2. Timeline: decisions, servo goals, fault windows.
    let (tl_area, tl_legend) = mid.split_horizontally(W - legend_w);
    let n = d.rows.len().max(1) as f64;
    let mut tl = ChartBuilder::on(&tl_area)
        .caption(
            "Decisions per process, fault windows shaded",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(110)
        .build_cartesian_2d(0f64..d.end_s, 0f64..n)?;
    let row_of = |name: &str| d.rows.iter().position(|r| r == name);
    // Row bands and labels, then the mesh over them.
    for (i, name) in d.rows.iter().enumerate() {
        let y0 = n - i as f64 - 1.0;
        if i % 2 == 0 {
            tl.draw_series(std::iter::once(Rectangle::new(
                [(0.0, y0), (d.end_s, y0 + 1.0)],
                RGBColor(246, 246, 246).filled(),
            )))?;
        }
        let (px, py) = tl.backend_coord(&(0.0, y0 + 0.5));
        root.draw(&Text::new(
            format!("{} {}", super::short_name(name), name),
            (px - 105, py - 7),
            ("sans-serif", 12).into_font(),
        ))?;
    }
    tl.configure_mesh()
        .disable_y_mesh()
        .y_labels(0)
        .x_desc("sim time (s)")
        .label_style(("sans-serif", 14))
        .light_line_style(RGBColor(235, 235, 235).mix(0.0))
        .draw()?;
    let mut decision_colours: BTreeMap<String, RGBColor> = BTreeMap::new();
    for (name, list) in &d.decisions {
        let Some(i) = row_of(name) else { continue };
        let y0 = n - i as f64 - 1.0;
        for (j, (t, text)) in list.iter().enumerate() {
            let next = decision_colours.len();
            let colour = *decision_colours
                .entry(text.clone())
                .or_insert_with(|| decision_colour(next));
            let to = list.get(j + 1).map(|x| x.0).unwrap_or(d.end_s);
            tl.draw_series(std::iter::once(Rectangle::new(
                [(*t, y0 + 0.2), (to, y0 + 0.8)],
                colour.mix(0.8).filled(),
            )))?;
            tl.draw_series(std::iter::once(Text::new(
                text.clone(),
                (*t, y0 + 0.75),
                ("sans-serif", 11).into_font().color(&WHITE),
            )))?;
        }
    }
    for (name, list) in &d.goals {
        let Some(i) = row_of(name) else { continue };
        let y0 = n - i as f64 - 1.0;
        tl.draw_series(
            list.iter()
                .map(|t| TriangleMarker::new((*t, y0 + 0.5), 5, RGBColor(30, 30, 30).filled())),
        )?;
    }
    // Fault windows last, over the decisions they interrupt.
    for w in &d.windows {
        let Some(i) = row_of(&w.target) else { continue };
        let y0 = n - i as f64 - 1.0;
        let to = w.to_s.unwrap_or(d.end_s);
        let colour = fault_colour(&w.kind);
        if w.kind == "restart" || to - w.from_s < d.end_s / 400.0 {
            tl.draw_series(std::iter::once(Rectangle::new(
                [(w.from_s, y0), (w.from_s + d.end_s / 400.0, y0 + 1.0)],
                colour.filled(),
            )))?;
        } else {
            tl.draw_series(std::iter::once(Rectangle::new(
                [(w.from_s, y0), (to, y0 + 1.0)],
                colour.mix(0.55).filled(),
            )))?;
            tl.draw_series(std::iter::once(Text::new(
                w.kind.clone(),
                (w.from_s, y0 + 0.8),
                ("sans-serif", 12).into_font(),
            )))?;
        }
    }
    let mut ly = 40;
    let mut legend = |area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
                      colour: RGBColor,
                      text: &str,
                      marker: bool|
     -> DrawResult<()> {
        if marker {
            area.draw(&TriangleMarker::new((20, ly), 5, colour.filled()))?;
        } else {
            area.draw(&Rectangle::new(
                [(8, ly - 6), (34, ly + 6)],
                colour.mix(0.6).filled(),
            ))?;
        }
        area.draw(&Text::new(
            text.to_string(),
            (42, ly - 7),
            label_font.clone(),
        ))?;
        ly += 20;
        Ok(())
    };
    for kind in ["kill", "pause", "restart"] {
        legend(
            &tl_legend,
            fault_colour(kind),
            &format!("fault: {kind}"),
            false,
        )?;
    }
    legend(&tl_legend, RGBColor(30, 30, 30), "servo goal", true)?;
    // An SAE controller's decisions are sentences, dozens of them: the legend shows what fits
    // in the panel (the bars carry their own labels) and says how many it left out.
    // Four entries above (three faults, the servo goal) from y = 40.
    let fit = ((timeline_h as i32 - 120 - 20) / 20).max(0) as usize;
    let shown = if decision_colours.len() > fit {
        fit.saturating_sub(1)
    } else {
        fit
    };
    for (text, colour) in decision_colours.iter().take(shown) {
        let mut text = format!("decision {text}");
        if text.chars().count() > 28 {
            text = text.chars().take(27).chain(std::iter::once('…')).collect();
        }
        legend(&tl_legend, *colour, &text, false)?;
    }
    if decision_colours.len() > shown {
        let more = decision_colours.len() - shown;
        tl_legend.draw(&Text::new(
            format!("+{more} more decisions"),
            (8, ly - 7),
            label_font.clone(),
        ))?;
    }

    // 3. Bus traffic.
    let (bus_area, bus_legend) = bottom.split_horizontally(W - legend_w);
    let max_rate = d
        .traffic
        .values()
        .flat_map(|v| v.iter().map(|p| p.1))
        .fold(1.0f64, f64::max);
    let mut bc = ChartBuilder::on(&bus_area)
        .caption(
            format!(
                "Bus traffic, frames/s by message class ({:.1} s bins)",
                d.bin_s
            ),
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..d.end_s, 0f64..max_rate * 1.1)?;
    bc.configure_mesh()
        .x_desc("sim time (s)")
        .y_desc("frames / s")
        .label_style(("sans-serif", 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (i, ((bus_name, class), pts)) in d.traffic.iter().enumerate() {
        let colour = module_colour(i);
        // Earlier series wider, so a series hidden under another still shows at its edges.
        let width = (d.traffic.len() - i) as u32 * 2;
        bc.draw_series(LineSeries::new(
            pts.iter().copied(),
            colour.stroke_width(width),
        ))?;
        let y = 40 + i as i32 * 20;
        bus_legend.draw(&PathElement::new(
            vec![(8, y), (36, y)],
            colour.stroke_width(3),
        ))?;
        bus_legend.draw(&Text::new(
            format!("{bus_name} {class}"),
            (44, y - 7),
            ("sans-serif", 12).into_font(),
        ))?;
    }
    root.present()?;
    Ok(())
}

/// Height of the floor panel.
const FLOOR_H: u32 = 700;

/// Panel 4: the SAE floor from above, one metre as long on both axes.
fn draw_floor(
    area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
    f: &FloorData,
    end_s: f64,
) -> DrawResult<()> {
    const LEGEND_W: u32 = 260;
    const CAPTION_H: u32 = 34;
    const MARGIN: u32 = 12;
    const X_LABELS: u32 = 40;
    const Y_LABELS: u32 = 60;
    let (w, h) = area.dim_in_pixel();
    let (caption, body) = area.split_vertically(CAPTION_H);
    let from = match f.kick {
        Some((t, k)) => format!("from the kick at {t:.1}s (strength {k:.2})"),
        None => "from the start".to_string(),
    };
    caption.draw(&Text::new(
        format!(
            "Floor (self-reassembly): cluster paths {from} to {end_s:.1}s, docks and sightings"
        ),
        (20, 8),
        ("sans-serif", 18).into_font(),
    ))?;
    // Any shape of plot keeps the scale equal: the ranges widen to the plot's aspect.
    let plot_w = w - LEGEND_W;
    let (plot_area, legend_area) = body.split_horizontally(plot_w);
    let (px, py) = (
        plot_w - 2 * MARGIN - Y_LABELS,
        h - CAPTION_H - 2 * MARGIN - X_LABELS,
    );
    let ((x0, x1), (y0, y1)) = f.ranges(px, py);
    let mut chart = ChartBuilder::on(&plot_area)
        .margin(MARGIN)
        .x_label_area_size(X_LABELS)
        .y_label_area_size(Y_LABELS)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    let font = ("sans-serif", 12).into_font();
    let colour_of = |c: u8| {
        let i = f.paths.keys().position(|k| *k == c).unwrap_or(c as usize);
        module_colour(i)
    };
    for (c, (_, pts)) in &f.paths {
        let colour = colour_of(*c);
        chart.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.1, p.2)),
            colour.stroke_width(2),
        ))?;
        if let Some(last) = pts.last() {
            chart.draw_series(std::iter::once(Circle::new(
                (last.1, last.2),
                5,
                colour.filled(),
            )))?;
        }
    }
    if let Some((t, _)) = f.kick {
        for c in f.paths.keys() {
            if let Some(p) = f.at(*c, t) {
                chart.draw_series(std::iter::once(Cross::new(p, 7, BLACK.stroke_width(2))))?;
            }
        }
        if let Some(p) = f.paths.keys().next().and_then(|c| f.at(*c, t)) {
            chart.draw_series(std::iter::once(Text::new(
                format!("kick {t:.1}s"),
                p,
                font.clone(),
            )))?;
        }
    }
    for (c, t) in &f.sightings {
        if let Some(p) = f.at(*c, *t) {
            chart.draw_series(std::iter::once(TriangleMarker::new(
                p,
                6,
                colour_of(*c).mix(0.8).filled(),
            )))?;
        }
    }
    for (i, dock) in f.docks.iter().enumerate() {
        let (Some(a), Some(b)) = (
            f.at(dock.clusters.0, dock.sim_s),
            f.at(dock.clusters.1, dock.sim_s),
        ) else {
            continue;
        };
        let p = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
        let colour = if dock.ended {
            RGBColor(150, 150, 150)
        } else {
            RGBColor(20, 20, 20)
        };
        chart.draw_series(std::iter::once(
            EmptyElement::at(p)
                + Rectangle::new([(-5, -5), (5, 5)], colour.filled())
                // Labels of docks made near each other step down so they do not overlap.
                + Text::new(
                    format!(
                        "{} at {:.1}s{}",
                        dock.faces,
                        dock.sim_s,
                        if dock.ended { " (came apart)" } else { "" }
                    ),
                    (9, -6 + 14 * (i as i32 % 3)),
                    font.clone().color(&colour),
                ),
        ))?;
    }
    // Legend: a line per cluster by role, then the markers.
    let mut y = 30;
    for (c, (role, _)) in &f.paths {
        legend_area.draw(&PathElement::new(
            vec![(8, y), (36, y)],
            colour_of(*c).stroke_width(3),
        ))?;
        legend_area.draw(&Text::new(
            format!("{role} (cluster {c})"),
            (44, y - 7),
            ("sans-serif", 14).into_font(),
        ))?;
        y += 22;
    }
    y += 10;
    legend_area.draw(&Cross::new((22, y), 6, BLACK.stroke_width(2)))?;
    legend_area.draw(&Text::new("kick", (44, y - 7), font.clone()))?;
    y += 20;
    legend_area.draw(&Rectangle::new(
        [(17, y - 5), (27, y + 5)],
        RGBColor(20, 20, 20).filled(),
    ))?;
    legend_area.draw(&Text::new("dock (faces, time)", (44, y - 7), font.clone()))?;
    y += 20;
    legend_area.draw(&TriangleMarker::new(
        (22, y),
        6,
        RGBColor(90, 90, 90).filled(),
    ))?;
    legend_area.draw(&Text::new(
        "saw its target (approaching)",
        (44, y - 7),
        font.clone(),
    ))?;
    y += 20;
    legend_area.draw(&Circle::new((22, y), 5, RGBColor(90, 90, 90).filled()))?;
    legend_area.draw(&Text::new("where it ended", (44, y - 7), font))?;
    Ok(())
}

pub fn run(args: &PlotArgs) -> anyhow::Result<i32> {
    let dir = match super::run_dir(&args.run_dir, "plot") {
        Ok(d) => d,
        Err(e) => return super::bad_input(e),
    };
    let progress = !args.json && std::io::stdout().is_terminal() && std::io::stderr().is_terminal();
    if progress {
        eprint!("plot: reading the run...");
    }
    let data = match gather(&dir) {
        Ok(d) => d,
        Err(e) => return super::bad_input(e),
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| dir.path().join("plot.svg"));
    // The default folder is the run's own; a folder given with --out must exist (a typo
    // would otherwise grow a tree of folders).
    if let Some(parent) = out.parent()
        && !parent.as_os_str().is_empty()
    {
        if args.out.is_some() && !parent.is_dir() {
            return super::bad_input(format!(
                "ckbot plot: --out {}: folder {} does not exist",
                out.display(),
                parent.display()
            ));
        }
        std::fs::create_dir_all(parent)?;
    }
    if progress {
        eprint!("\rplot: drawing...           ");
    }
    draw(&data, &out).map_err(|e| anyhow::anyhow!("drawing {}: {e}", out.display()))?;
    if progress {
        eprintln!("\r{:30}", "");
    }
    let reports: usize = data.angles.values().map(Vec::len).sum();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "out": out.display().to_string(),
                "modules": data.angles.len(),
                "position_reports": reports,
                "decisions": data.decisions.values().map(Vec::len).sum::<usize>(),
                "faults": data.windows.len(),
                "rows": data.rows,
            })
        );
    } else {
        println!(
            "wrote {} ({} modules with {reports} position reports, {} fault windows)",
            out.display(),
            data.angles.len(),
            data.windows.len()
        );
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::sae::{ClusterTruth, DockRecord, PathSample, Role, SaeTruth};
    use serde_json::json;

    /// Three clusters kicked apart at 5 s, the left leg crawling back to the torso and
    /// docking at 20 s.
    fn truth() -> SaeTruth {
        let mut path = Vec::new();
        for i in 0..=50 {
            let t = i as f64 * 0.5;
            let f = ((t - 5.0) / 15.0).clamp(0.0, 1.0);
            path.push(PathSample {
                sim_s: t,
                cluster: 0,
                x: 0.0,
                y: 0.0,
            });
            path.push(PathSample {
                sim_s: t,
                cluster: 1,
                x: -0.9 + f * 0.64,
                y: 0.3 - f * 0.3,
            });
            path.push(PathSample {
                sim_s: t,
                cluster: 2,
                x: 0.8,
                y: 0.6 - 0.01 * t,
            });
        }
        let cluster = |index, role| ClusterTruth {
            index,
            role,
            x: 0.0,
            y: 0.0,
            heading_deg: 0.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        };
        SaeTruth {
            clusters: vec![
                cluster(0, Role::Torso),
                cluster(1, Role::Left),
                cluster(2, Role::Right),
            ],
            docks: vec![
                // Before the kick: not on this panel.
                DockRecord {
                    sim_s: 1.0,
                    a: (0xa1.into(), 4),
                    b: (0xc2.into(), 5),
                    clusters: (0, 2),
                    ended_s: Some(5.0),
                },
                DockRecord {
                    sim_s: 20.0,
                    a: (0xa1.into(), 3),
                    b: (0xb2.into(), 5),
                    clusters: (0, 1),
                    ended_s: None,
                },
            ],
            kicks: vec![(5.0, 1.0)],
            stood_s: None,
            walked_m: 0.0,
            torso: None,
            path,
        }
    }

    fn events() -> BTreeMap<u8, Vec<serde_json::Value>> {
        let phase = |t: f64, to: &str| json!({"event": "phase", "sim_s": t, "from": "searching", "to": to, "decision": "x"});
        BTreeMap::from([
            (
                1,
                vec![phase(2.0, "approaching"), phase(8.0, "approaching")],
            ),
            (2, vec![phase(9.0, "searching")]),
        ])
    }

    #[test]
    fn the_floor_starts_at_the_last_kick_and_places_docks_between_their_clusters() {
        let f = FloorData::from_truth(&truth(), &events()).unwrap();
        assert_eq!(f.from_s, 5.0);
        assert_eq!(f.kick, Some((5.0, 1.0)));
        assert_eq!(f.paths[&1].0, "left");
        assert_eq!(f.paths[&1].1.first().unwrap().0, 5.0);
        // Only the approach after the kick.
        assert_eq!(f.sightings, vec![(1, 8.0)]);
        assert_eq!(f.docks.len(), 1);
        assert_eq!(f.docks[0].faces, "0xa1:3-0xb2:5");
        let (x, y) = f.at(1, 12.5).unwrap();
        assert!((x - (-0.9 + 0.5 * 0.64)).abs() < 1e-9 && (y - 0.15).abs() < 1e-9);
        // Equal scale: a metre as many pixels on both axes.
        let ((x0, x1), (y0, y1)) = f.ranges(1000, 500);
        assert!(((x1 - x0) / 1000.0 - (y1 - y0) / 500.0).abs() < 1e-12);
        assert!(x0 < -0.9 && x1 > 0.8 && y0 < 0.0 && y1 > 0.6);
        // No path: no panel.
        assert!(FloorData::from_truth(&SaeTruth::default(), &BTreeMap::new()).is_none());
    }

    #[test]
    fn an_sae_plot_draws_the_floor_with_roles_and_dock_labels() {
        let dir = std::env::temp_dir().join(format!("ckbot-plot-floor-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("plot.svg");
        let d = PlotData {
            end_s: 25.0,
            bin_s: 1.0,
            rows: vec!["submodule-0".into(), "camera-0".into()],
            floor: FloorData::from_truth(&truth(), &events()),
            ..Default::default()
        };
        draw(&d, &out).unwrap();
        let svg = std::fs::read_to_string(&out).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        assert!(svg.starts_with("<svg"), "{}", &svg[..80.min(svg.len())]);
        for want in [
            "Floor (self-reassembly)",
            "torso (cluster 0)",
            "left (cluster 1)",
            "right (cluster 2)",
            "0xa1:3-0xb2:5 at 20.0s",
            "kick 5.0s",
            "x (m)",
        ] {
            assert!(svg.contains(want), "{want} not in the SVG");
        }
        assert!(!svg.contains("0xc2"), "a dock before the kick is not drawn");
        // A run without SAE: no floor panel.
        let plain = PlotData {
            end_s: 10.0,
            bin_s: 1.0,
            ..Default::default()
        };
        let out2 =
            std::env::temp_dir().join(format!("ckbot-plot-plain-{}.svg", std::process::id()));
        draw(&plain, &out2).unwrap();
        let svg = std::fs::read_to_string(&out2).unwrap();
        std::fs::remove_file(&out2).ok();
        assert!(!svg.contains("Floor"));
    }
}
