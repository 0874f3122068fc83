//! The frame of a plot panel: ranges padded evenly around the data, round ticks without "−0",
//! a boxed axis with typeset labels ([`super::text`]), and legends set outside the data.
//! Shared by `fit.png` ([`super::plot`]) and the sweep's figures ([`super::figures`]).

use plotters::coord::Shift;
use plotters::prelude::*;

use super::text::{self, Mode, Place};

/// Marker shapes (the paper's symbols for φ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    Circle,
    Triangle,
    Square,
    Diamond,
    Pentagon,
    Hexagon,
}

impl Marker {
    pub const ALL: [Marker; 6] = [
        Marker::Circle,
        Marker::Triangle,
        Marker::Square,
        Marker::Diamond,
        Marker::Pentagon,
        Marker::Hexagon,
    ];
    /// Vertices around (0, 0) in pixels (y down), radius `r`; the polygons are scaled so that
    /// every shape covers about the area of the circle.
    fn vertices(self, r: f64) -> Vec<(i32, i32)> {
        let (n, start, scale) = match self {
            Marker::Circle => (20, 0.0, 1.0),
            Marker::Triangle => (3, -90.0, 1.25),
            Marker::Square => (4, 45.0, 1.1),
            Marker::Diamond => (4, 0.0, 1.25),
            Marker::Pentagon => (5, -90.0, 1.1),
            Marker::Hexagon => (6, 0.0, 1.1),
        };
        (0..n)
            .map(|k| {
                let a = (start + 360.0 * k as f64 / n as f64).to_radians();
                (
                    (r * scale * a.cos()).round() as i32,
                    (r * scale * a.sin()).round() as i32,
                )
            })
            .collect()
    }

    /// The marker's outline around `at` (pixels), closed.
    pub fn outline(self, at: (i32, i32), radius: f64) -> Vec<(i32, i32)> {
        let mut v: Vec<(i32, i32)> = self
            .vertices(radius)
            .into_iter()
            .map(|(x, y)| (x + at.0, y + at.1))
            .collect();
        v.push(v[0]);
        v
    }
}

/// Line dash patterns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dash {
    Solid,
    Dashed,
    Dotted,
}

impl Dash {
    /// (dash, gap) lengths in pixels; None for a solid line.
    pub fn pattern(self) -> Option<(u32, u32)> {
        match self {
            Dash::Solid => None,
            Dash::Dashed => Some((9, 6)),
            Dash::Dotted => Some((2, 4)),
        }
    }
}

/// Axis range around [lo, hi] (and 0 if asked) with 5 % of the width on either side, never
/// empty.
pub fn padded(lo: f64, hi: f64, include_zero: bool) -> (f64, f64) {
    let (lo, hi) = if include_zero {
        (lo.min(0.0), hi.max(0.0))
    } else {
        (lo, hi)
    };
    let width = hi - lo;
    if width > 0.0 {
        (lo - 0.05 * width, hi + 0.05 * width)
    } else {
        let pad = 0.5 * lo.abs().max(1e-3);
        (lo - pad, hi + pad)
    }
}

/// Tick positions on an axis and how to write them.
#[derive(Debug, Clone, PartialEq)]
pub struct Ticks {
    pub values: Vec<f64>,
    /// Spacing of the ticks.
    pub step: f64,
    /// Decimals of a fixed-point label; None: labels as m×10^e.
    decimals: Option<usize>,
}

/// Round ticks (steps of 1, 2 or 5 × 10^k) inside [lo, hi], about `target` of them.
pub fn ticks(lo: f64, hi: f64, target: usize) -> Ticks {
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    let values: Vec<f64> = (first..=last)
        .map(|k| {
            let v = k as f64 * step;
            // k = 0 is exactly 0 (never −0.0 nor 1e-17).
            if k == 0 {
                0.0
            } else {
                v
            }
        })
        .collect();
    let biggest = values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let decimals = if biggest >= 1e5 || (biggest > 0.0 && biggest < 1e-3) {
        None
    } else {
        Some((-(step.log10() + 1e-9).floor()).max(0.0) as usize)
    };
    Ticks {
        values,
        step,
        decimals,
    }
}

impl Ticks {
    /// The label of tick value `v`: fixed point with the decimals the step needs, a true
    /// minus sign, never "−0"; m×10^e (markup) for very large or small values.
    pub fn label(&self, v: f64) -> String {
        let v = if v.abs() < 1e-9 * self.step { 0.0 } else { v };
        let text = match self.decimals {
            Some(d) => format!("{v:.d$}"),
            None if v == 0.0 => "0".to_string(),
            None => {
                let e = v.abs().log10().floor() as i32;
                let d = (-((self.step / 10f64.powi(e)).log10() + 1e-9).floor()).max(0.0) as usize;
                times_ten_to(v, d)
            }
        };
        text.replace('-', "−")
    }
}

/// `v` as m×10^e in markup ([`super::text`]), the mantissa with `decimals` decimals and a true
/// minus in the exponent.
pub fn times_ten_to(v: f64, decimals: usize) -> String {
    let e = v.abs().log10().floor() as i32;
    let m = v / 10f64.powi(e);
    let exp = if e < 0 {
        format!("−{}", -e)
    } else {
        e.to_string()
    };
    format!("{m:.decimals$}×10^{{{exp}}}")
}

/// Type sizes of a panel, in pixels.
#[derive(Debug, Clone, Copy)]
pub struct Fonts {
    pub title: f64,
    pub label: f64,
    pub tick: f64,
    pub legend: f64,
}

/// How a legend entry looks: a line sample, a marker, or both.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Colour, dash and width of the line.
    pub line: Option<(RGBColor, Dash, u32)>,
    /// Shape, fill (None: hollow) and outline colour of the marker.
    pub marker: Option<(Marker, Option<RGBColor>, RGBColor)>,
}

/// One legend entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// Markup ([`super::text`]).
    pub label: String,
    pub sample: Sample,
}

/// Width of a legend's sample, gap to its text, and gap between columns, in pixels.
const SAMPLE_WIDTH: f64 = 28.0;
const SAMPLE_GAP: f64 = 6.0;
const COLUMN_GAP: f64 = 18.0;

/// Radius of the markers, pixels.
pub const MARKER_RADIUS: f64 = 5.0;

/// Columns and rows of a legend of `entries` set in `width` pixels, and its height.
pub fn legend_shape(entries: &[Entry], width: f64, size: f64) -> (usize, usize, f64) {
    if entries.is_empty() {
        return (0, 0, 0.0);
    }
    let cols = (((width + COLUMN_GAP) / column_width(entries, size)).floor() as usize)
        .clamp(1, entries.len());
    let rows = entries.len().div_ceil(cols);
    (cols, rows, rows as f64 * row_height(size) + 10.0)
}

/// Width of a legend column: its widest entry (sample, gap, text) and the gap to the next.
fn column_width(entries: &[Entry], size: f64) -> f64 {
    entries
        .iter()
        .map(|e| SAMPLE_WIDTH + SAMPLE_GAP + text::width(&e.label, size))
        .fold(0.0, f64::max)
        + COLUMN_GAP
}

fn row_height(size: f64) -> f64 {
    (1.5 * size).ceil()
}

/// Draws the sample of an entry with its left end at `at` (pixels, vertical centre).
pub fn draw_sample<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    sample: &Sample,
    at: (i32, i32),
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let w = SAMPLE_WIDTH as i32;
    if let Some((color, dash, width)) = sample.line {
        let style = color.stroke_width(width);
        // Dashes drawn as segments so that the pattern shows in the short sample.
        let segments: Vec<(i32, i32)> = match dash.pattern() {
            None => vec![(0, w)],
            Some((on, off)) => (0..w)
                .step_by((on + off) as usize)
                .map(|s| (s, (s + on as i32).min(w)))
                .collect(),
        };
        for (a, b) in segments {
            area.draw(&PathElement::new(
                vec![(at.0 + a, at.1), (at.0 + b, at.1)],
                style,
            ))
            .map_err(err)?;
        }
    }
    if let Some((m, fill, outline)) = sample.marker {
        draw_marker(area, m, (at.0 + w / 2, at.1), fill, outline).map_err(err)?;
    }
    Ok(())
}

/// A marker at `at` (pixels): filled, or hollow where `fill` is None.
pub fn draw_marker<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    m: Marker,
    at: (i32, i32),
    fill: Option<RGBColor>,
    outline: RGBColor,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let ring = m.outline(at, MARKER_RADIUS);
    if let Some(fill) = fill {
        area.draw(&Polygon::new(ring.clone(), fill.filled()))?;
    }
    area.draw(&PathElement::new(ring, outline.stroke_width(1)))
}

/// Draws a legend in the rectangle from `origin` (pixels, upper left) `width` wide, in columns.
pub fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    mode: Mode,
    entries: &[Entry],
    origin: (i32, i32),
    width: f64,
    size: f64,
) -> Result<(), String> {
    let (cols, _, _) = legend_shape(entries, width, size);
    if cols == 0 {
        return Ok(());
    }
    // Columns as wide as the widest entry, not stretched over the width.
    let col_width = column_width(entries, size);
    let rh = row_height(size);
    for (k, e) in entries.iter().enumerate() {
        let (row, col) = (k / cols, k % cols);
        let x = origin.0 + (col as f64 * col_width) as i32;
        let y = origin.1 + (row as f64 * rh + rh / 2.0) as i32;
        draw_sample(area, &e.sample, (x, y))?;
        text::draw(
            area,
            mode,
            &e.label,
            size,
            &BLACK,
            (x + (SAMPLE_WIDTH + SAMPLE_GAP) as i32, y),
            Place::LEFT_CENTER,
        )?;
    }
    Ok(())
}

/// What a panel's frame shows.
#[derive(Debug, Clone)]
pub struct Frame<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub x: (f64, f64),
    pub y: (f64, f64),
    /// Pixels kept free below the axis labels (for a legend).
    pub below: f64,
}

/// Colours of the frame.
const AXIS: RGBColor = RGBColor(40, 40, 40);
const GRID: RGBColor = RGBColor(228, 228, 228);
const TICK_LENGTH: i32 = 5;
const TICK_COUNT: usize = 6;

/// Where [`draw_frame`] put things.
pub struct Drawn<DB: DrawingBackend> {
    /// The data area: pixels of the plotting rectangle, as a drawing area.
    pub plot: DrawingArea<DB, Shift>,
    /// Upper-left corner and size of the data area within the panel.
    pub plot_rect: (i32, i32, i32, i32),
    /// Where a legend below the axis labels starts (pixels from the panel's top).
    pub below_top: i32,
}

/// Draws title, grid, box, ticks and axis labels on `area` and returns the data area.
pub fn draw_frame<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    mode: Mode,
    frame: &Frame,
    fonts: &Fonts,
) -> Result<Drawn<DB>, String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    let xt = ticks(frame.x.0, frame.x.1, TICK_COUNT);
    let yt = ticks(frame.y.0, frame.y.1, TICK_COUNT);
    let y_labels: Vec<String> = yt.values.iter().map(|&v| yt.label(v)).collect();
    let y_tick_width = y_labels
        .iter()
        .map(|l| text::width(l, fonts.tick))
        .fold(0.0, f64::max);
    let top = 8 + if frame.title.is_empty() {
        0
    } else {
        (1.6 * fonts.title).ceil() as i32
    };
    let left = (1.7 * fonts.label + y_tick_width + 12.0).ceil() as i32;
    let right = 20;
    let x_ticks_height = (1.4 * fonts.tick).ceil() as i32 + TICK_LENGTH + 2;
    let x_label_height = (1.6 * fonts.label).ceil() as i32;
    let bottom = x_ticks_height + x_label_height + frame.below.ceil() as i32 + 4;
    let (pw, ph) = ((w - left - right).max(10), (h - top - bottom).max(10));
    let px = |v: f64| left + ((v - frame.x.0) / (frame.x.1 - frame.x.0) * (pw - 1) as f64) as i32;
    let py = |v: f64| top + ((frame.y.1 - v) / (frame.y.1 - frame.y.0) * (ph - 1) as f64) as i32;
    let line = |a: (i32, i32), b: (i32, i32), c: &RGBColor| {
        area.draw(&PathElement::new(vec![a, b], c.stroke_width(1)))
            .map_err(err)
    };
    if !frame.title.is_empty() {
        text::draw(
            area,
            mode,
            frame.title,
            fonts.title,
            &BLACK,
            (left + pw / 2, 6),
            Place::CENTER_TOP,
        )?;
    }
    for &v in &xt.values {
        let x = px(v);
        line((x, top), (x, top + ph - 1), &GRID)?;
        line((x, top + ph - 1), (x, top + ph - 1 + TICK_LENGTH), &AXIS)?;
        text::draw(
            area,
            mode,
            &xt.label(v),
            fonts.tick,
            &BLACK,
            (x, top + ph + TICK_LENGTH + 2),
            Place::CENTER_TOP,
        )?;
    }
    for (&v, label) in yt.values.iter().zip(&y_labels) {
        let y = py(v);
        line((left, y), (left + pw - 1, y), &GRID)?;
        line((left - TICK_LENGTH, y), (left, y), &AXIS)?;
        text::draw(
            area,
            mode,
            label,
            fonts.tick,
            &BLACK,
            (left - TICK_LENGTH - 3, y),
            Place::RIGHT_CENTER,
        )?;
    }
    area.draw(&Rectangle::new(
        [(left, top), (left + pw - 1, top + ph - 1)],
        AXIS.stroke_width(1),
    ))
    .map_err(err)?;
    text::draw(
        area,
        mode,
        frame.x_label,
        fonts.label,
        &BLACK,
        (left + pw / 2, top + ph + x_ticks_height + 2),
        Place::CENTER_TOP,
    )?;
    text::draw(
        area,
        mode,
        frame.y_label,
        fonts.label,
        &BLACK,
        ((0.85 * fonts.label).ceil() as i32 + 2, top + ph / 2),
        Place::UPWARD,
    )?;
    let plot = area.clone().shrink((left, top), (pw, ph));
    Ok(Drawn {
        plot,
        plot_rect: (left, top, pw, ph),
        below_top: top + ph + x_ticks_height + x_label_height + 4,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_never_negative_zero() {
        let t = ticks(-0.0123, 0.41, 6);
        assert!((t.step - 0.1).abs() < 1e-15);
        let labels: Vec<String> = t.values.iter().map(|&v| t.label(v)).collect();
        assert_eq!(labels, ["0.0", "0.1", "0.2", "0.3", "0.4"]);
        let t = ticks(-0.31, 0.05, 8);
        let labels: Vec<String> = t.values.iter().map(|&v| t.label(v)).collect();
        assert_eq!(
            labels,
            ["−0.30", "−0.25", "−0.20", "−0.15", "−0.10", "−0.05", "0.00", "0.05"]
        );
        // A −0 that rounding would produce is written 0.
        assert_eq!(t.label(-1e-18), "0.00");
        let t = ticks(0.0, 30.0, 6);
        assert!((t.step - 5.0).abs() < 1e-12);
        assert_eq!(t.label(25.0), "25");
        let t = ticks(0.0, 4e-4, 4);
        assert_eq!(t.label(2e-4), "2×10^{−4}");
    }

    #[test]
    fn padding_is_even_on_both_sides() {
        let (a, b) = padded(1.0, 3.0, false);
        assert!((1.0 - a - (b - 3.0)).abs() < 1e-12 && (b - 3.0 - 0.1).abs() < 1e-12);
        let (a, b) = padded(0.2, 0.4, true);
        assert!((a + 0.02).abs() < 1e-12 && (b - 0.42).abs() < 1e-12);
        let (a, b) = padded(2.0, 2.0, false);
        assert!(a < 2.0 && b > 2.0);
    }

    #[test]
    fn legends_wrap_into_columns_that_fit() {
        let e = |l: &str| Entry {
            label: l.into(),
            sample: Sample {
                line: None,
                marker: Some((Marker::Circle, None, BLACK)),
            },
        };
        let entries: Vec<Entry> = (0..5).map(|k| e(&format!("Bq = {k}0"))).collect();
        let (cols, rows, height) = legend_shape(&entries, 1000.0, 12.0);
        assert_eq!((cols, rows), (5, 1));
        let (cols, rows, h2) = legend_shape(&entries, 150.0, 12.0);
        assert_eq!((cols, rows), (1, 5));
        assert!(h2 > 3.0 * height, "{h2} vs {height}");
    }
}
