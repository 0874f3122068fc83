//! Figure text: symbols with sub- and superscripts and bars (t_L, Σ^v_xz, D̄), laid out with the
//! embedded font's own metrics.
//!
//! Markup: `_{…}` is a subscript, `^{…}` a superscript (braces required, so that file names with
//! underscores stay as they are), and a combining macron (U+0304) or dot (U+0307) after a
//! character draws a bar or a dot over it, so "D\u{304}" is D̄ and "γ\u{307}" is γ̇. Everything
//! else is plain Unicode.
//!
//! Two ways to put text on a backend ([`Mode`]): plotters' bitmap text places every glyph's ink
//! at the pen position, ignoring the font's side bearings (digits such as "10" come out spaced),
//! so PNGs are drawn glyph by glyph at positions laid out here; an SVG viewer lays out text
//! itself, so SVGs get one text element per span.

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, PxScale, ScaleFont};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontTransform;

use super::plot::DEJAVU_SANS;

/// How text reaches the backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Glyph by glyph (bitmaps).
    Glyphs,
    /// One text element per span (SVG).
    Spans,
}

/// Size of sub- and superscripts relative to the text.
const SCRIPT_SCALE: f64 = 0.7;
/// Baseline shift of a subscript (down) and superscript (up), in units of the text size.
const SUB_SHIFT: f64 = 0.22;
const SUP_SHIFT: f64 = 0.38;
/// Ascent and descent used to anchor text vertically, in units of the size.
const ASCENT: f64 = 0.76;
const DESCENT: f64 = 0.24;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Level {
    Base,
    Sub,
    Sup,
}

/// A mark over a character.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Accent {
    Bar,
    Dot,
}

/// A run of text at one level, with an accent over it.
#[derive(Debug, Clone, PartialEq)]
struct Span {
    text: String,
    level: Level,
    accent: Option<Accent>,
}

fn accent(c: char) -> Option<Accent> {
    match c {
        '\u{304}' => Some(Accent::Bar),
        '\u{307}' => Some(Accent::Dot),
        _ => None,
    }
}

/// Splits markup into spans.
fn parse(markup: &str) -> Vec<Span> {
    let mut spans: Vec<Span> = Vec::new();
    let mut push = |text: &str, level: Level| {
        // A character followed by a combining accent becomes a span of its own.
        let chars: Vec<char> = text.chars().collect();
        let mut plain = String::new();
        let mut i = 0;
        while i < chars.len() {
            match chars.get(i + 1).copied().and_then(accent) {
                Some(a) if accent(chars[i]).is_none() => {
                    if !plain.is_empty() {
                        spans.push(Span {
                            text: std::mem::take(&mut plain),
                            level,
                            accent: None,
                        });
                    }
                    spans.push(Span {
                        text: chars[i].to_string(),
                        level,
                        accent: Some(a),
                    });
                    i += 2;
                }
                _ => {
                    if accent(chars[i]).is_none() {
                        plain.push(chars[i]);
                    }
                    i += 1;
                }
            }
        }
        if !plain.is_empty() {
            spans.push(Span {
                text: plain,
                level,
                accent: None,
            });
        }
    };
    let mut rest = markup;
    let mut base = String::new();
    while let Some(k) = rest.find(['_', '^']) {
        let level = if rest[k..].starts_with('_') {
            Level::Sub
        } else {
            Level::Sup
        };
        let after = &rest[k + 1..];
        match (after.starts_with('{'), after.find('}')) {
            (true, Some(close)) => {
                base.push_str(&rest[..k]);
                push(&base, Level::Base);
                base.clear();
                push(&after[1..close], level);
                rest = &after[close + 1..];
            }
            _ => {
                base.push_str(&rest[..=k]);
                rest = after;
            }
        }
    }
    base.push_str(rest);
    push(&base, Level::Base);
    spans
}

/// The text without markup, as a reader would type it (for tests and plain outputs).
pub fn plain(markup: &str) -> String {
    parse(markup).into_iter().map(|s| s.text).collect()
}

fn font() -> &'static FontRef<'static> {
    static FONT: OnceLock<FontRef<'static>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(DEJAVU_SANS).expect("embedded font"))
}

/// Size in pixels and baseline shift (down positive) of a span level.
fn level_metrics(level: Level, size: f64) -> (f64, f64) {
    match level {
        Level::Base => (size, 0.0),
        Level::Sub => (size * SCRIPT_SCALE, SUB_SHIFT * size),
        Level::Sup => (size * SCRIPT_SCALE, -SUP_SHIFT * size),
    }
}

/// Advance width of a string at `size` pixels, with kerning.
fn advance(text: &str, size: f64) -> f64 {
    let f = font().as_scaled(PxScale::from(size as f32));
    let mut x = 0.0f32;
    let mut prev = None;
    for c in text.chars() {
        let id = f.glyph_id(c);
        if let Some(p) = prev {
            x += f.kern(p, id);
        }
        x += f.h_advance(id);
        prev = Some(id);
    }
    x as f64
}

/// Pen position of every span and the total width, in pixels at `size`. A superscript
/// followed directly by a subscript (or the other way round) is stacked, as in typeset
/// Σ^v_xz: both start at the same pen position and the wider one sets the advance.
fn layout(spans: &[Span], size: f64) -> (Vec<f64>, f64) {
    let mut at = Vec::with_capacity(spans.len());
    let mut pen = 0.0;
    // Start and width of the script just placed, if the span before was one.
    let mut script: Option<(Level, f64, f64)> = None;
    for s in spans {
        let w = advance(&s.text, level_metrics(s.level, size).0);
        match (s.level, script) {
            (Level::Sub | Level::Sup, Some((prev, start, pw))) if prev != s.level => {
                at.push(start);
                pen = start + pw.max(w);
                script = None;
            }
            (Level::Sub | Level::Sup, _) => {
                at.push(pen);
                script = Some((s.level, pen, w));
                pen += w;
            }
            (Level::Base, _) => {
                at.push(pen);
                script = None;
                pen += w;
            }
        }
    }
    (at, pen)
}

/// Width in pixels of `markup` at `size`.
pub fn width(markup: &str, size: f64) -> f64 {
    layout(&parse(markup), size).1
}

/// Where text sits relative to its anchor point, and whether it reads upwards (a y-axis label).
#[derive(Clone, Copy)]
pub struct Place {
    pub h: HPos,
    pub v: VPos,
    pub upward: bool,
}

impl Place {
    pub const LEFT_TOP: Place = Place {
        h: HPos::Left,
        v: VPos::Top,
        upward: false,
    };
    pub const LEFT_CENTER: Place = Place {
        h: HPos::Left,
        v: VPos::Center,
        upward: false,
    };
    pub const CENTER_TOP: Place = Place {
        h: HPos::Center,
        v: VPos::Top,
        upward: false,
    };
    pub const CENTER: Place = Place {
        h: HPos::Center,
        v: VPos::Center,
        upward: false,
    };
    pub const RIGHT_CENTER: Place = Place {
        h: HPos::Right,
        v: VPos::Center,
        upward: false,
    };
    /// Reading upwards, centred on the anchor.
    pub const UPWARD: Place = Place {
        h: HPos::Center,
        v: VPos::Center,
        upward: true,
    };
}

/// Draws `markup` at `size` pixels in `color` on `area` (pixel coordinates), anchored at `at`.
pub fn draw<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    mode: Mode,
    markup: &str,
    size: f64,
    color: &RGBColor,
    at: (i32, i32),
    place: Place,
) -> Result<(), String> {
    let spans = parse(markup);
    let (pens, total) = layout(&spans, size);
    // Text-local frame: x along the text from its start, y down from the anchor, baseline at
    // y = `baseline`.
    let x_start = match place.h {
        HPos::Left => 0.0,
        HPos::Center => -total / 2.0,
        HPos::Right => -total,
    };
    let baseline = match place.v {
        VPos::Top => ASCENT * size,
        VPos::Center => (ASCENT - DESCENT) * size / 2.0,
        VPos::Bottom => -DESCENT * size,
    };
    // Local (x, y) to the area's pixels.
    let to_screen = |x: f64, y: f64| -> (i32, i32) {
        if place.upward {
            (
                (at.0 as f64 + y).round() as i32,
                (at.1 as f64 - x).round() as i32,
            )
        } else {
            (
                (at.0 as f64 + x).round() as i32,
                (at.1 as f64 + y).round() as i32,
            )
        }
    };
    let transform = if place.upward {
        FontTransform::Rotate270
    } else {
        FontTransform::None
    };
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    for (span, offset) in spans.iter().zip(pens) {
        let pen = x_start + offset;
        let (px, shift) = level_metrics(span.level, size);
        let base_y = baseline + shift;
        let style = TextStyle::from(("sans-serif", px).into_font())
            .color(color)
            .pos(Pos::new(HPos::Left, VPos::Top))
            .transform(transform.clone());
        let span_width = advance(&span.text, px);
        match mode {
            Mode::Spans => {
                // SVG viewers put the baseline 0.76 em below a top-anchored point.
                let at = to_screen(pen, base_y - 0.76 * px);
                area.draw_text(&span.text, &style, at).map_err(err)?;
            }
            Mode::Glyphs => {
                // plotters draws a glyph's ink from the anchor point, its baseline half the
                // size below it: place each glyph at its pen position plus its side bearing.
                let f = font().as_scaled(PxScale::from(px as f32));
                let mut x = pen;
                let mut prev = None;
                let mut buf = [0u8; 4];
                for c in span.text.chars() {
                    let id = f.glyph_id(c);
                    if let Some(p) = prev {
                        x += f.kern(p, id) as f64;
                    }
                    prev = Some(id);
                    let glyph = id.with_scale_and_position(f.scale(), ab_glyph::point(0.0, 0.0));
                    if let Some(outline) = font().outline_glyph(glyph) {
                        let bounds = outline.px_bounds();
                        // plotters puts the glyph's top at trunc(px/2 + top) below the anchor;
                        // anchor so that it lands at the rounded exact place instead.
                        let top = px as f32 / 2.0 + bounds.min.y;
                        let cut = top as i32;
                        let mut at = to_screen(
                            x.round() + bounds.min.x as f64,
                            base_y - px / 2.0 + top as f64,
                        );
                        if place.upward {
                            at.0 -= cut;
                        } else {
                            at.1 -= cut;
                        }
                        area.draw_text(c.encode_utf8(&mut buf), &style, at)
                            .map_err(err)?;
                    }
                    x += f.h_advance(id) as f64;
                }
            }
        }
        if let Some(accent) = span.accent {
            // The accent just above the tallest glyph of the span.
            let f = font().as_scaled(PxScale::from(px as f32));
            let top = span
                .text
                .chars()
                .filter_map(|c| {
                    let g = f
                        .glyph_id(c)
                        .with_scale_and_position(f.scale(), ab_glyph::point(0.0, 0.0));
                    font().outline_glyph(g).map(|o| o.px_bounds().min.y as f64)
                })
                .fold(-0.7 * px, f64::min);
            let y = base_y + top - (0.08 * px).max(1.5);
            let thick = (px / 14.0).round().max(1.0);
            match accent {
                Accent::Bar => {
                    let inset = 0.08 * span_width;
                    area.draw(&PathElement::new(
                        vec![
                            to_screen(pen + inset, y),
                            to_screen(pen + span_width - inset, y),
                        ],
                        color.stroke_width(thick as u32),
                    ))
                    .map_err(err)?;
                }
                Accent::Dot => {
                    let r = (0.07 * px).max(1.0);
                    area.draw(&Circle::new(
                        to_screen(pen + 0.55 * span_width, y - r),
                        r.round() as i32,
                        color.filled(),
                    ))
                    .map_err(err)?;
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markup_splits_into_levels_and_bars() {
        let s = parse("Σ^{v}_{xz} / μ");
        let levels: Vec<(&str, Level)> = s.iter().map(|s| (s.text.as_str(), s.level)).collect();
        assert_eq!(
            levels,
            [
                ("Σ", Level::Base),
                ("v", Level::Sup),
                ("xz", Level::Sub),
                (" / μ", Level::Base)
            ]
        );
        let d = parse("D\u{304} (steady D)/μγ\u{307}");
        assert_eq!(d[0].text, "D");
        assert_eq!(d[0].accent, Some(Accent::Bar));
        assert_eq!(d[1].text, " (steady D)/μ");
        assert_eq!(d[1].accent, None);
        assert_eq!(d[2].text, "γ");
        assert_eq!(d[2].accent, Some(Accent::Dot));
        // Underscores without braces are text (run folders, file names).
        assert_eq!(
            plain("missing a_b/capsules.csv"),
            "missing a_b/capsules.csv"
        );
        assert_eq!(plain("t_{L} (units of t*)"), "tL (units of t*)");
        assert_eq!(plain("x^{"), "x^{");
    }

    /// Σ^v_xz stacks its scripts: the sub- and superscript start at the same place, and the
    /// symbol is as wide as Σ plus the wider script, not plus both.
    #[test]
    fn scripts_after_one_another_are_stacked() {
        let size = 20.0;
        let spans = parse("Σ^{v}_{xz} = 1");
        let (at, total) = layout(&spans, size);
        assert_eq!(at[1], at[2], "{at:?}");
        let script = |t: &str| advance(t, size * SCRIPT_SCALE);
        let sigma = advance("Σ", size);
        assert!((at[3] - (sigma + script("xz"))).abs() < 1e-9, "{at:?}");
        assert!((total - at[3] - advance(" = 1", size)).abs() < 1e-9);
        assert!((width("Σ^{v}_{xz}", size) - (sigma + script("xz").max(script("v")))).abs() < 1e-9);
        // Scripts apart from one another are not stacked.
        let (apart, _) = layout(&parse("t_{L} x^{2}"), size);
        assert!(apart[3] > apart[1]);
    }

    #[test]
    fn widths_follow_the_font() {
        // Scripts are smaller than the same letters at the base level.
        assert!(width("t_{L}", 14.0) < width("tL", 14.0));
        assert!(width("tL", 14.0) > 0.0);
        // Twice the size, twice the width (up to rounding of the hinting-free metrics).
        let r = width("Bq = 10", 28.0) / width("Bq = 10", 14.0);
        assert!((r - 2.0).abs() < 1e-3, "{r}");
    }
}
