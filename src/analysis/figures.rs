//! The paper's figures from a sweep (`capsflow plot DIR`): Guglietta et al. (2023) Figs. 2, 4–6,
//! 8–14 from `DIR/summary.csv` ([`crate::sweep`]) and the run folders' `capsules.csv`,
//! `fit.csv` and `suspension.csv`, each as PNG and SVG.
//!
//! Encoding as in the paper: colour by Bq (its sequential reds: Bq = 0, 10, 25, 50 are
//! `fff4f1`, `fdcab6`, `fa694a`, `67000e` as marker fills with black outlines; lines use a
//! darker ramp so that Bq = 0 shows on white; other Bq interpolate), marker by φ (circle: the
//! single capsule, then triangle, square, diamond, pentagon, hexagon for φ = 0.01, 0.1, 0.2,
//! 0.3, 0.4). Error bars are the runs' ± err. The single capsule is the N = 1 runs (or, without
//! N, the smallest φ). φ groups are the runs' φ rounded to two significant digits.
//!
//! Missing values (NaN, absent columns or files) are skipped, and so are D̄, t_L and ω of fits
//! that did not converge (`converged` = 0). A panel without data is drawn
//! empty with a note saying what it lacks, and a figure without any data is still written,
//! with that note, so every figure file exists after `plot` and says why it is empty. Against
//! Ca_eff, a run without Ca_eff (no μ_r) is placed at its Ca, and the axis label says so.

use crate::io::csv::Table;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::frame::{
    draw_frame, draw_legend, legend_shape, padded, Entry, Fonts, Frame, Sample, MARKER_RADIUS,
};
use super::plot::{ensure_font, min_max, with_suffix};
use super::text::{self, Mode, Place};

/// One row of `summary.csv`: the run folder and its numeric columns.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub run: String,
    pub values: BTreeMap<String, f64>,
}

impl Row {
    /// A column's value, NaN when absent or not a number.
    pub fn get(&self, key: &str) -> f64 {
        self.values.get(key).copied().unwrap_or(f64::NAN)
    }
}

/// Reads `summary.csv` (any columns; `run` is the run folder, other cells are read as
/// numbers, non-numbers become NaN).
pub fn read_summary(path: &Path) -> Result<Vec<Row>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .with_context(|| format!("{} is empty", path.display()))?
        .split(',')
        .map(str::to_string)
        .collect();
    let run_col = header.iter().position(|h| *h == "run");
    let mut rows = Vec::new();
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let cells = crate::io::csv::split_line(line);
        let mut values = BTreeMap::new();
        for (h, c) in header.iter().zip(&cells) {
            values.insert(h.to_string(), c.trim().parse::<f64>().unwrap_or(f64::NAN));
        }
        let run = run_col
            .and_then(|k| cells.get(k))
            .map_or(String::new(), |s| s.to_string());
        rows.push(Row { run, values });
    }
    Ok(rows)
}

pub use super::frame::{Dash, Marker};

/// One series of a panel: points (x, y, ± err in y; NaN err = none), drawn as markers, a line
/// (in x order), or both.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend entry; empty = not in the legend.
    pub label: String,
    /// Marker fill (markers) and line colour.
    pub fill: RGBColor,
    pub stroke: RGBColor,
    pub marker: Option<Marker>,
    pub line: Option<Dash>,
    pub points: Vec<(f64, f64, f64)>,
}

impl Series {
    /// The points that are drawn (finite x and y).
    pub fn drawn(&self) -> usize {
        self.points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .count()
    }
}

/// One panel: axes, series, and a note drawn when it has no data.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Why the panel is empty, if it is.
    pub empty_note: String,
}

impl Panel {
    fn new(title: &str, x: &str, y: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x.into(),
            y_label: y.into(),
            series: Vec::new(),
            empty_note: "no data".into(),
        }
    }
    fn points(&self) -> usize {
        self.series.iter().map(Series::drawn).sum()
    }
}

/// A figure: panels on a grid of `columns`.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// File stem, e.g. `fig04_single_capsule_vs_ca`.
    pub name: String,
    pub title: String,
    pub columns: usize,
    pub panels: Vec<Panel>,
}

impl Figure {
    /// Series with data, over all panels.
    pub fn series(&self) -> usize {
        self.panels
            .iter()
            .flat_map(|p| &p.series)
            .filter(|s| s.drawn() > 0)
            .count()
    }
}

/// A figure written by [`write_figure`].
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    pub name: String,
    pub png: PathBuf,
    pub svg: PathBuf,
    /// Series with data.
    pub series: usize,
    /// Legend entries (labelled series with data).
    pub legend: usize,
    /// Points over all series.
    pub points: usize,
    /// Panels without data.
    pub empty_panels: usize,
}

impl Written {
    /// One line for the terminal.
    pub fn describe(&self) -> String {
        let empty = if self.points == 0 {
            " — no data, written with a note".to_string()
        } else if self.empty_panels > 0 {
            format!(", {} empty panel(s)", self.empty_panels)
        } else {
            String::new()
        };
        format!(
            "{}: {} series, {} points{empty} ({}, .svg)",
            self.name,
            self.series,
            self.points,
            self.png.display()
        )
    }
}

/// Width of a panel and height of its chart (without the legend below it), pixels.
const PANEL_SIZE: (u32, u32) = (520, 390);
const SINGLE_PANEL_SIZE: (u32, u32) = (760, 540);
const TITLE_HEIGHT: u32 = 40;
const TITLE_SIZE: f64 = 22.0;
/// Side margin of a legend below a chart, pixels.
const LEGEND_MARGIN: u32 = 16;

const FONTS: Fonts = Fonts {
    title: 16.0,
    label: 15.0,
    tick: 12.0,
    legend: 12.5,
};

/// The legend entries of a panel: its labelled series with data.
fn legend_entries(p: &Panel) -> Vec<Entry> {
    p.series
        .iter()
        .filter(|s| !s.label.is_empty() && s.drawn() > 0)
        .map(|s| Entry {
            label: s.label.clone(),
            sample: Sample {
                line: s.line.map(|d| (s.stroke, d, 2)),
                marker: s.marker.map(|m| (m, Some(s.fill), BLACK)),
            },
        })
        .collect()
}

/// Height of the legend below a panel `width` pixels wide.
fn legend_height(p: &Panel, width: u32) -> u32 {
    let width = width.saturating_sub(2 * LEGEND_MARGIN) as f64;
    legend_shape(&legend_entries(p), width, FONTS.legend)
        .2
        .ceil() as u32
}

/// Panel width, and the height of each row of panels (chart plus its tallest legend).
fn layout(fig: &Figure, cols: usize) -> (u32, Vec<u32>) {
    let base = if fig.panels.len() == 1 {
        SINGLE_PANEL_SIZE
    } else {
        PANEL_SIZE
    };
    let rows = fig
        .panels
        .chunks(cols)
        .map(|row| {
            base.1
                + row
                    .iter()
                    .map(|p| legend_height(p, base.0))
                    .max()
                    .unwrap_or(0)
        })
        .collect::<Vec<u32>>();
    (base.0, if rows.is_empty() { vec![base.1] } else { rows })
}

/// Writes `dir/<name>.png` and `.svg`.
pub fn write_figure(fig: &Figure, dir: &Path) -> Result<Written> {
    ensure_font().map_err(|e| anyhow::anyhow!("{e}"))?;
    let cols = fig.columns.clamp(1, fig.panels.len().max(1));
    let (panel_width, row_heights) = layout(fig, cols);
    let size = (
        panel_width * cols as u32,
        row_heights.iter().sum::<u32>() + TITLE_HEIGHT,
    );
    let stem = dir.join(&fig.name);
    let (png, svg) = (with_suffix(&stem, ".png"), with_suffix(&stem, ".svg"));
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        draw_figure(root, fig, cols, (panel_width, &row_heights), Mode::Glyphs)
            .map_err(|e| anyhow::anyhow!("drawing {}: {e}", png.display()))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        draw_figure(root, fig, cols, (panel_width, &row_heights), Mode::Spans)
            .map_err(|e| anyhow::anyhow!("drawing {}: {e}", svg.display()))?;
    }
    let with_data = || {
        fig.panels
            .iter()
            .flat_map(|p| &p.series)
            .filter(|s| s.drawn() > 0)
    };
    Ok(Written {
        name: fig.name.clone(),
        png,
        svg,
        series: fig.series(),
        legend: with_data().filter(|s| !s.label.is_empty()).count(),
        points: fig.panels.iter().map(Panel::points).sum(),
        empty_panels: fig.panels.iter().filter(|p| p.points() == 0).count(),
    })
}

/// A title's type size: [`TITLE_SIZE`], smaller where that would not fit in `width`.
pub(crate) fn title_size(title: &str, width: f64) -> f64 {
    let w = text::width(title, TITLE_SIZE);
    if w > width {
        (TITLE_SIZE * width / w).floor().max(9.0)
    } else {
        TITLE_SIZE
    }
}

fn draw_figure<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    fig: &Figure,
    cols: usize,
    (panel_width, row_heights): (u32, &[u32]),
    mode: Mode,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let (w, h) = root.dim_in_pixel();
    let size = title_size(&fig.title, w as f64 - 20.0);
    text::draw(
        &root,
        mode,
        &fig.title,
        size,
        &BLACK,
        (
            w as i32 / 2,
            ((TITLE_HEIGHT as f64 - 1.1 * size) / 2.0) as i32,
        ),
        Place::CENTER_TOP,
    )?;
    let body = root
        .clone()
        .shrink((0, TITLE_HEIGHT), (w, h.saturating_sub(TITLE_HEIGHT)));
    let xs: Vec<u32> = (1..cols as u32).map(|c| c * panel_width).collect();
    let ys: Vec<u32> = row_heights
        .iter()
        .scan(0, |acc, h| {
            *acc += h;
            Some(*acc)
        })
        .take(row_heights.len().saturating_sub(1))
        .collect();
    let areas = body.split_by_breakpoints(xs, ys);
    for (panel, area) in fig.panels.iter().zip(areas) {
        draw_panel(&area, panel, mode)?;
    }
    root.present().map_err(err)
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
    mode: Mode,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let finite = |v: &&(f64, f64, f64)| v.0.is_finite() && v.1.is_finite();
    let xs = p.series.iter().flat_map(|s| &s.points).filter(finite);
    let (x_lo, x_hi) = min_max(xs.clone().map(|v| v.0));
    let ys = xs.flat_map(|v| {
        let err = if v.2.is_finite() { v.2.abs() } else { 0.0 };
        [v.1 - err, v.1 + err]
    });
    let (y_lo, y_hi) = min_max(ys);
    let empty = !x_lo.is_finite();
    let (x0, x1) = if empty {
        (0.0, 1.0)
    } else {
        padded(x_lo, x_hi, false)
    };
    let (y0, y1) = if empty {
        (0.0, 1.0)
    } else {
        padded(y_lo, y_hi, false)
    };
    let (width, _) = area.dim_in_pixel();
    let entries = legend_entries(p);
    let legend_width = width.saturating_sub(2 * LEGEND_MARGIN) as f64;
    let below = legend_shape(&entries, legend_width, FONTS.legend).2;
    let drawn = draw_frame(
        area,
        mode,
        &Frame {
            title: &p.title,
            x_label: &p.x_label,
            y_label: &p.y_label,
            x: (x0, x1),
            y: (y0, y1),
            below,
        },
        &FONTS,
    )?;
    if empty {
        let (_, _, pw, ph) = drawn.plot_rect;
        return text::draw(
            &drawn.plot,
            mode,
            &p.empty_note,
            FONTS.tick + 1.0,
            &RGBColor(120, 120, 120),
            (pw / 2, ph / 2),
            Place::CENTER,
        );
    }
    let mut chart = ChartBuilder::on(&drawn.plot)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    for s in &p.series {
        let mut pts: Vec<(f64, f64, f64)> =
            s.points.iter().copied().filter(|v| finite(&v)).collect();
        if pts.is_empty() {
            continue;
        }
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let line_style = s.stroke.stroke_width(2);
        chart
            .draw_series(
                pts.iter()
                    .filter(|v| v.2.is_finite() && v.2 > 0.0)
                    .map(|v| {
                        ErrorBar::new_vertical(
                            v.0,
                            v.1 - v.2,
                            v.1,
                            v.1 + v.2,
                            BLACK.stroke_width(1),
                            6,
                        )
                    }),
            )
            .map_err(e)?;
        let line = pts.iter().map(|v| (v.0, v.1));
        match s.line.map(Dash::pattern) {
            Some(None) => {
                chart
                    .draw_series(LineSeries::new(line, line_style))
                    .map_err(e)?;
            }
            Some(Some((on, off))) => {
                chart
                    .draw_series(DashedLineSeries::new(line, on, off, line_style))
                    .map_err(e)?;
            }
            None => {}
        }
        if let Some(m) = s.marker {
            let fill = s.fill;
            chart
                .draw_series(pts.iter().map(|v| {
                    let ring = m.outline((0, 0), MARKER_RADIUS);
                    EmptyElement::at((v.0, v.1))
                        + Polygon::new(ring.clone(), fill.filled())
                        + PathElement::new(ring, BLACK.stroke_width(1))
                }))
                .map_err(e)?;
        }
    }
    draw_legend(
        area,
        mode,
        &entries,
        (LEGEND_MARGIN as i32, drawn.below_top),
        legend_width,
        FONTS.legend,
    )
}

/// The paper's Bq knots and colours: marker fills, and a darker ramp for lines.
const BQ_KNOTS: [f64; 4] = [0.0, 10.0, 25.0, 50.0];
const BQ_FILL: [(u8, u8, u8); 4] = [
    (255, 244, 241),
    (253, 202, 182),
    (250, 105, 74),
    (103, 0, 14),
];
const BQ_LINE: [(u8, u8, u8); 4] = [(244, 165, 130), (239, 101, 72), (203, 24, 29), (103, 0, 14)];

fn ramp(bq: f64, colours: &[(u8, u8, u8); 4]) -> RGBColor {
    let bq = if bq.is_finite() {
        bq.clamp(0.0, 50.0)
    } else {
        0.0
    };
    let k = (0..3).find(|&k| bq <= BQ_KNOTS[k + 1]).unwrap_or(2);
    let t = (bq - BQ_KNOTS[k]) / (BQ_KNOTS[k + 1] - BQ_KNOTS[k]);
    let mix = |a: u8, b: u8| (a as f64 + t * (b as f64 - a as f64)).round() as u8;
    let (a, b) = (colours[k], colours[k + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The marker fill of a Bq.
pub fn bq_fill(bq: f64) -> RGBColor {
    ramp(bq, &BQ_FILL)
}
/// The line colour of a Bq.
pub fn bq_line(bq: f64) -> RGBColor {
    ramp(bq, &BQ_LINE)
}

/// The paper's φ values after the single capsule, with their markers.
const PAPER_PHI: [f64; 5] = [0.01, 0.1, 0.2, 0.3, 0.4];

/// A φ group: the single capsule, or a suspension at a rounded φ.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct PhiGroup {
    pub single: bool,
    /// φ rounded to two significant digits.
    pub phi: f64,
}

impl PhiGroup {
    pub fn marker(&self) -> Marker {
        if self.single {
            return Marker::Circle;
        }
        let nearest = PAPER_PHI.iter().enumerate().min_by(|a, b| {
            (a.1.ln() - self.phi.ln())
                .abs()
                .total_cmp(&(b.1.ln() - self.phi.ln()).abs())
        });
        match nearest {
            Some((k, p)) if (p / self.phi).ln().abs() < 0.2 => Marker::ALL[k + 1],
            _ => Marker::ALL[1 + (self.phi * 1e3) as usize % 5],
        }
    }
    pub fn label(&self) -> String {
        if self.single {
            format!("single capsule (φ = {})", fmt_num(self.phi))
        } else {
            format!("φ = {}", fmt_num(self.phi))
        }
    }
}

/// Two significant digits.
fn round2(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let e = 10f64.powi(v.abs().log10().floor() as i32 - 1);
    (v / e).round() * e
}

fn fmt_num(v: f64) -> String {
    let s = format!("{:.6}", round2(v));
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

/// The rows as read, with the groupings the figures use.
struct Data<'a> {
    dir: &'a Path,
    rows: &'a [Row],
    min_phi: f64,
}

impl<'a> Data<'a> {
    fn new(dir: &'a Path, rows: &'a [Row]) -> Self {
        let min_phi = rows
            .iter()
            .map(|r| r.get("phi"))
            .filter(|v| v.is_finite())
            .fold(f64::INFINITY, f64::min);
        Self { dir, rows, min_phi }
    }
    fn group(&self, r: &Row) -> PhiGroup {
        let n = r.get("N");
        let phi = r.get("phi");
        PhiGroup {
            single: n == 1.0 || (n.is_nan() && phi == self.min_phi),
            phi: round2(phi),
        }
    }
    fn singles(&self) -> Vec<&'a Row> {
        self.rows.iter().filter(|r| self.group(r).single).collect()
    }
    /// φ groups present, single capsule first.
    fn groups(&self) -> Vec<PhiGroup> {
        let mut g: Vec<PhiGroup> = self
            .rows
            .iter()
            .map(|r| self.group(r))
            .filter(|g| g.phi.is_finite())
            .collect();
        g.sort_by(|a, b| b.single.cmp(&a.single).then(a.phi.total_cmp(&b.phi)));
        g.dedup();
        g
    }
    fn bqs(rows: &[&Row]) -> Vec<f64> {
        let mut b: Vec<f64> = rows
            .iter()
            .map(|r| r.get("Bq"))
            .filter(|v| v.is_finite())
            .collect();
        b.sort_by(f64::total_cmp);
        b.dedup();
        b
    }
}

/// A series of `rows` at one Bq: y (± err) against x.
fn series_of(
    rows: &[&Row],
    bq: f64,
    marker: Marker,
    label: String,
    point: &dyn Fn(&Row) -> (f64, f64, f64),
) -> Series {
    Series {
        label,
        fill: bq_fill(bq),
        stroke: bq_line(bq),
        marker: Some(marker),
        line: Some(Dash::Solid),
        points: rows
            .iter()
            .filter(|r| r.get("Bq") == bq)
            .map(|r| point(r))
            .collect(),
    }
}

/// One series per Bq of `rows`.
fn by_bq(rows: &[&Row], marker: Marker, point: &dyn Fn(&Row) -> (f64, f64, f64)) -> Vec<Series> {
    Data::bqs(rows)
        .into_iter()
        .map(|bq| series_of(rows, bq, marker, format!("Bq = {}", fmt_num(bq)), point))
        .collect()
}

/// One series per φ group of `groups` and Bq, over the rows that pass `keep`; series without a
/// finite value are left out.
fn by_bq_and_phi(
    d: &Data,
    groups: &[PhiGroup],
    keep: &dyn Fn(&Row) -> bool,
    point: &dyn Fn(&Row) -> (f64, f64, f64),
) -> Vec<Series> {
    let mut out = Vec::new();
    for g in groups {
        let rows: Vec<&Row> = d
            .rows
            .iter()
            .filter(|r| d.group(r) == *g && keep(r))
            .collect();
        for bq in Data::bqs(&rows) {
            let label = format!("Bq = {}, {}", fmt_num(bq), g.label());
            let s = series_of(&rows, bq, g.marker(), label, point);
            if s.points.iter().any(|p| p.1.is_finite()) {
                out.push(s);
            }
        }
    }
    out
}

fn col(name: &'static str) -> impl Fn(&Row) -> (f64, f64, f64) {
    move |r: &Row| (r.get("Ca"), value(r, name), r.get(&format!("{name}_err")))
}

/// A column's value, NaN (left out) for D̄, t_L and ω of a fit that did not converge.
fn value(r: &Row, key: &str) -> f64 {
    let fitted = matches!(key, "D_bar" | "t_L" | "omega");
    if fitted && r.get("converged") == 0.0 {
        f64::NAN
    } else {
        r.get(key)
    }
}

/// Ca_eff, or Ca where it is missing.
fn ca_eff(r: &Row) -> f64 {
    let v = r.get("Ca_eff");
    if v.is_finite() {
        v
    } else {
        r.get("Ca")
    }
}

const SINGLE_NOTE: &str = "no single-capsule runs (N = 1) in summary.csv";

/// Every figure of the paper that a sweep feeds, built from `rows` and the run folders of `dir`.
pub fn figures(dir: &Path, rows: &[Row]) -> Vec<Figure> {
    let d = Data::new(dir, rows);
    let singles = d.singles();
    let mut out = vec![fig02(&d, &singles)];
    // Fig. 4: single capsule against Ca.
    let mut panels = Vec::new();
    for (title, y, key) in [
        (
            "(a) steady deformation",
            "D\u{304} (steady D of the fit)",
            "D_bar",
        ),
        ("(b) inclination", "θ (rad)", "theta"),
        ("(c) loading time", "t_{L}/t*", "t_L"),
        ("(d) frequency", "ω t*", "omega"),
    ] {
        let mut p = Panel::new(title, "Ca", y);
        p.series = by_bq(&singles, Marker::Circle, &col(key));
        p.empty_note = SINGLE_NOTE.into();
        panels.push(p);
    }
    out.push(Figure {
        name: "fig04_single_capsule_vs_ca".into(),
        title: "Fig. 4: single capsule, steady deformation and transient against Ca".into(),
        columns: 2,
        panels,
    });
    out.push(fig05(&d, &singles));
    // Fig. 6: radii of the single capsule.
    let panels = (1..=3)
        .map(|i| {
            let key: &'static str = ["r1", "r2", "r3"][i - 1];
            let mut p = Panel::new(
                &format!("({}) r_{{{i}}}/R", ["a", "b", "c"][i - 1]),
                "Ca",
                &format!("r_{{{i}}}/R"),
            );
            p.series = by_bq(&singles, Marker::Circle, &move |r: &Row| {
                let radius = r.get("R");
                (
                    r.get("Ca"),
                    r.get(key) / radius,
                    r.get(&format!("{key}_err")) / radius,
                )
            });
            p.empty_note = SINGLE_NOTE.into();
            p
        })
        .collect();
    out.push(Figure {
        name: "fig06_radii_vs_ca".into(),
        title: "Fig. 6: single capsule, main radii against Ca".into(),
        columns: 3,
        panels,
    });
    out.push(fig08(&d));
    // Figs. 9–11, 13: one panel per φ against Ca_eff.
    let missing_eff = rows.iter().any(|r| !r.get("Ca_eff").is_finite());
    let x_eff = if missing_eff {
        "Ca_{eff} = Ca μ_{r} (Ca where μ_{r} is missing)"
    } else {
        "Ca_{eff} = Ca μ_{r}"
    };
    for (name, title, y, key) in [
        (
            "fig09_deformation_vs_ca_eff",
            "Fig. 9: capsule-averaged steady deformation",
            "⟨D\u{304}⟩ (capsule-averaged steady D)",
            "D_bar",
        ),
        (
            "fig10_inclination_vs_ca_eff",
            "Fig. 10: capsule-averaged inclination",
            "⟨θ⟩ (rad)",
            "theta",
        ),
        (
            "fig11_loading_time_vs_ca_eff",
            "Fig. 11: capsule-averaged loading time",
            "⟨t_{L}⟩/t*",
            "t_L",
        ),
        (
            "fig13_frequency_vs_ca_eff",
            "Fig. 13: capsule-averaged frequency",
            "⟨ω⟩ t*",
            "omega",
        ),
    ] {
        if name.starts_with("fig13") {
            out.push(fig12(&d));
        }
        out.push(per_phi(&d, name, title, &[(y, key)], x_eff, 3));
    }
    out.push(per_phi(
        &d,
        "fig14_radii_vs_ca_eff",
        "Fig. 14: capsule-averaged main radii",
        &[
            ("⟨r_{1}⟩/R", "r1"),
            ("⟨r_{2}⟩/R", "r2"),
            ("⟨r_{3}⟩/R", "r3"),
        ],
        x_eff,
        0,
    ));
    out
}

/// Panels per φ group (columns) and per quantity (rows); `columns` = 0: one column per group.
fn per_phi(
    d: &Data,
    name: &str,
    title: &str,
    quantities: &[(&str, &'static str)],
    x: &str,
    columns: usize,
) -> Figure {
    let groups = d.groups();
    let mut panels = Vec::new();
    for (qi, &(y, key)) in quantities.iter().enumerate() {
        for (gi, g) in groups.iter().enumerate() {
            let rows: Vec<&Row> = d.rows.iter().filter(|r| d.group(r) == *g).collect();
            let letter = (b'a' + (qi * groups.len() + gi) as u8 % 26) as char;
            let mut p = Panel::new(&format!("({letter}) {}", g.label()), x, y);
            let radius = key.starts_with('r');
            p.series = by_bq(&rows, g.marker(), &move |r: &Row| {
                let scale = if radius { r.get("R") } else { 1.0 };
                (
                    ca_eff(r),
                    value(r, key) / scale,
                    r.get(&format!("{key}_err")) / scale,
                )
            });
            panels.push(p);
        }
    }
    if panels.is_empty() {
        let mut p = Panel::new("", x, quantities[0].0);
        p.empty_note = "no runs in summary.csv".into();
        panels.push(p);
    }
    Figure {
        name: name.into(),
        title: format!("{title} against Ca_{{eff}}, one panel per φ"),
        columns: if columns == 0 {
            groups.len().max(1)
        } else {
            columns
        },
        panels,
    }
}

/// The single-capsule runs at the Ca closest to the paper's Ca = 0.2 of Figs. 2 and 5.
fn runs_near_ca02<'a>(singles: &[&'a Row]) -> Option<(f64, Vec<&'a Row>)> {
    let ca = singles
        .iter()
        .map(|r| r.get("Ca"))
        .filter(|v| v.is_finite() && *v > 0.0)
        .min_by(|a, b| {
            (a.ln() - 0.2f64.ln())
                .abs()
                .total_cmp(&(b.ln() - 0.2f64.ln()).abs())
        })?;
    let rows = singles
        .iter()
        .copied()
        .filter(|r| r.get("Ca") == ca)
        .collect();
    Some((ca, rows))
}

/// A one-panel figure against time at the Ca of [`runs_near_ca02`].
fn time_figure(name: &str, title: &str, ca: Option<f64>, p: Panel) -> Figure {
    Figure {
        name: name.into(),
        title: match ca {
            Some(ca) => format!("{title} at Ca = {}", fmt_num(ca)),
            None => title.into(),
        },
        columns: 1,
        panels: vec![p],
    }
}

/// At most this many markers per D(t) series.
const MAX_MARKERS: usize = 60;

fn fig02(d: &Data, singles: &[&Row]) -> Figure {
    let mut p = Panel::new("", "t/t*", "D");
    p.empty_note = SINGLE_NOTE.into();
    let near = runs_near_ca02(singles);
    let ca = near.as_ref().map(|n| n.0);
    let mut missing = Vec::new();
    if let Some((_, rows)) = near {
        for bq in Data::bqs(&rows) {
            let Some(r) = rows.iter().find(|r| r.get("Bq") == bq) else {
                continue;
            };
            let run = d.dir.join(&r.run);
            let Ok(series) = super::series::read_capsules_csv(&run.join("capsules.csv")) else {
                missing.push(format!("{}/capsules.csv", r.run));
                continue;
            };
            let Some(k) = series.header.iter().position(|h| h == "D") else {
                continue;
            };
            let times = &series.times[0];
            let mean: Vec<f64> = (0..times.len())
                .map(|i| {
                    series
                        .columns
                        .iter()
                        .map(|c| c[k].get(i).copied().unwrap_or(f64::NAN))
                        .sum::<f64>()
                        / series.columns.len() as f64
                })
                .collect();
            let stride = times.len().div_ceil(MAX_MARKERS).max(1);
            p.series.push(Series {
                label: format!("Bq = {}", fmt_num(bq)),
                fill: bq_fill(bq),
                stroke: bq_line(bq),
                marker: Some(Marker::Circle),
                line: None,
                points: times
                    .iter()
                    .zip(&mean)
                    .step_by(stride)
                    .map(|(&t, &v)| (t, v, f64::NAN))
                    .collect(),
            });
            if let Some((d_bar, t_l, omega)) = read_average_fit(&run.join("fit.csv")) {
                let (t0, t1) = min_max(times.iter().copied());
                p.series.push(Series {
                    label: String::new(),
                    fill: bq_fill(bq),
                    stroke: bq_line(bq),
                    marker: None,
                    line: Some(Dash::Solid),
                    points: (0..300)
                        .map(|i| {
                            let t = t0 + (t1 - t0) * i as f64 / 299.0;
                            (t, super::transient_model(t, d_bar, t_l, omega), f64::NAN)
                        })
                        .collect(),
                });
            }
        }
        if !missing.is_empty() {
            p.empty_note = format!("missing {}", missing.join(", "));
        }
    }
    time_figure(
        "fig02_deformation_vs_time",
        "Fig. 2: single capsule, D(t/t*) and its fit",
        ca,
        p,
    )
}

/// D̄, t_L, ω of the capsule-averaged fit (capsule −1) in a `fit.csv`.
fn read_average_fit(path: &Path) -> Option<(f64, f64, f64)> {
    let table = read_table(path)?;
    let row = table
        .rows
        .iter()
        .find(|r| table.get(r, "capsule") == Some(-1.0))?;
    Some((
        table.get(row, "D_bar")?,
        table.get(row, "t_L")?,
        table.get(row, "omega")?,
    ))
}

/// A run's numeric CSV, or None when it is missing or damaged (the figure notes the gap).
fn read_table(path: &Path) -> Option<Table> {
    Table::read(path).ok()
}

fn fig05(d: &Data, singles: &[&Row]) -> Figure {
    let mut p = Panel::new("", "t/t*", "Σ_{xz}/(μγ\u{307})");
    p.empty_note = "no suspension.csv (sxz_elastic, sxz_viscous, sxz_particle) in the single-capsule run folders".into();
    let near = runs_near_ca02(singles);
    let ca = near.as_ref().map(|n| n.0);
    if let Some((_, rows)) = near {
        let bqs = Data::bqs(&rows);
        // The paper shows the smallest and largest Bq.
        let shown: Vec<f64> = match (bqs.first(), bqs.last()) {
            (Some(&a), Some(&b)) if a != b => vec![a, b],
            (Some(&a), _) => vec![a],
            _ => vec![],
        };
        for bq in shown {
            let Some(r) = rows.iter().find(|r| r.get("Bq") == bq) else {
                continue;
            };
            let Some(t) = read_table(&d.dir.join(&r.run).join("suspension.csv")) else {
                continue;
            };
            let Some(time) = t.column("time") else {
                continue;
            };
            for (key, what, dash) in [
                ("sxz_elastic", "elastic", Dash::Dotted),
                ("sxz_viscous", "viscous", Dash::Dashed),
                ("sxz_particle", "total", Dash::Solid),
            ] {
                let values = match (t.column(key), key) {
                    (Some(v), _) => v,
                    (None, "sxz_particle") => {
                        match (t.column("sxz_elastic"), t.column("sxz_viscous")) {
                            (Some(a), Some(b)) => a.iter().zip(&b).map(|(a, b)| a + b).collect(),
                            _ => continue,
                        }
                    }
                    _ => continue,
                };
                p.series.push(Series {
                    label: format!("Bq = {}, {what}", fmt_num(bq)),
                    fill: bq_fill(bq),
                    stroke: if bq == 0.0 {
                        RGBColor(230, 120, 20)
                    } else {
                        bq_line(bq)
                    },
                    marker: None,
                    line: Some(dash),
                    points: time
                        .iter()
                        .zip(&values)
                        .map(|(&t, &v)| (t, v, f64::NAN))
                        .collect(),
                });
            }
        }
    }
    time_figure(
        "fig05_particle_stress_vs_time",
        "Fig. 5: single capsule, particle stress Σ_{xz}(t)",
        ca,
        p,
    )
}

fn fig08(d: &Data) -> Figure {
    let groups: Vec<PhiGroup> = d.groups().into_iter().filter(|g| !g.single).collect();
    // The paper's panel (a) shows φ = 0.1 and 0.4; all suspensions where those are absent.
    let paper: Vec<PhiGroup> = groups
        .iter()
        .copied()
        .filter(|g| g.phi == 0.1 || g.phi == 0.4)
        .collect();
    let shown = if paper.len() == 2 { paper } else { groups };
    let mut a = Panel::new("(a) against Ca", "Ca", "μ_{r} = μ_{s}/μ");
    a.empty_note = if shown.is_empty() {
        "no suspension runs (N > 1) in summary.csv".into()
    } else {
        "no μ_r in summary.csv for the suspension runs (runs without the suspension stress)".into()
    };
    a.series = by_bq_and_phi(d, &shown, &|_| true, &col("mu_r"));
    // (b) against φ at the largest Ca, with Einstein's and Batchelor's predictions.
    let ca_max = d
        .rows
        .iter()
        .map(|r| r.get("Ca"))
        .filter(|v| v.is_finite())
        .fold(f64::NAN, f64::max);
    let mut b = Panel::new(
        &format!("(b) against φ at Ca = {}", fmt_num(ca_max)),
        "φ",
        "μ_{r} = μ_{s}/μ",
    );
    b.empty_note = format!("no μ_r in summary.csv at Ca = {}", fmt_num(ca_max));
    let rows: Vec<&Row> = d.rows.iter().filter(|r| r.get("Ca") == ca_max).collect();
    for bq in Data::bqs(&rows) {
        let mut s = series_of(
            &rows,
            bq,
            Marker::Square,
            format!("Bq = {}", fmt_num(bq)),
            &|r: &Row| (r.get("phi"), r.get("mu_r"), r.get("mu_r_err")),
        );
        s.line = None;
        if s.points.iter().any(|p| p.1.is_finite()) {
            b.series.push(s);
        }
    }
    if !b.series.is_empty() {
        let phi_max = rows
            .iter()
            .map(|r| r.get("phi"))
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max);
        let curve = |f: &dyn Fn(f64) -> f64| -> Vec<(f64, f64, f64)> {
            (0..=50)
                .map(|i| {
                    let phi = phi_max * i as f64 / 50.0;
                    (phi, f(phi), f64::NAN)
                })
                .collect()
        };
        for (label, dash, f) in [
            (
                "Einstein 1 + 2.5φ",
                Dash::Solid,
                &(|p: f64| 1.0 + 2.5 * p) as &dyn Fn(f64) -> f64,
            ),
            (
                "Batchelor 1 + 2.5φ + 5.2φ^{2}",
                Dash::Dashed,
                &|p: f64| 1.0 + 2.5 * p + 5.2 * p * p,
            ),
        ] {
            b.series.push(Series {
                label: label.into(),
                fill: BLACK,
                stroke: BLACK,
                marker: None,
                line: Some(dash),
                points: curve(f),
            });
        }
    }
    Figure {
        name: "fig08_relative_viscosity".into(),
        title: "Fig. 8: relative viscosity of the suspension".into(),
        columns: 2,
        panels: vec![a, b],
    }
}

fn fig12(d: &Data) -> Figure {
    let mut p = Panel::new("", "Ca", "Σ^{v}_{xz}/Σ^{p}_{xz}");
    p.empty_note = "no sigma_v_over_sigma_p in summary.csv for runs with Bq > 0".into();
    p.series = by_bq_and_phi(d, &d.groups(), &|r| r.get("Bq") > 0.0, &|r: &Row| {
        (r.get("Ca"), r.get("sigma_v_over_sigma_p"), f64::NAN)
    });
    Figure {
        name: "fig12_viscous_stress_fraction".into(),
        title: "Fig. 12: viscous part of the particle stress".into(),
        columns: 1,
        panels: vec![p],
    }
}

/// `capsflow plot DIR`: every figure from `DIR/summary.csv` into `out` (created).
pub fn plot_sweep(dir: &Path, out: &Path) -> Result<Vec<Written>> {
    let rows = read_summary(&dir.join("summary.csv"))?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    figures(dir, &rows)
        .iter()
        .map(|f| write_figure(f, out))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_titles_shrink_to_fit_their_figure() {
        let title = "Fig. 9: capsule-averaged steady deformation against Ca_{eff}, one panel per φ";
        // One grid panel (520 px) is narrower than this title at the full size.
        let room = PANEL_SIZE.0 as f64 - 20.0;
        assert!(text::width(title, TITLE_SIZE) > room);
        let size = title_size(title, room);
        assert!(
            size < TITLE_SIZE && text::width(title, size) <= room,
            "{size}"
        );
        // A title that fits keeps its size.
        assert_eq!(title_size("Fig. 2", room), TITLE_SIZE);
    }
}
