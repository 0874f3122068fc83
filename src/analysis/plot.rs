//! Plot of the deformation D against t/t*: samples as hollow markers on a thin light line, the
//! transient fit ([`super::fit`]) as a thick line, one colour per series, as in Fig. 2 of
//! Guglietta et al. (2023) (a single capsule at Ca = 0.2 for several Bq). Beside the axes, out
//! of the data's way: the legend and, per series, the fitted D̄, t_L and ω with their errors,
//! and whether the fit is to be trusted (and why not). Written as PNG and SVG with `plotters`.
//!
//! Text is laid out with DejaVu Sans, embedded in the binary (`assets/fonts/DejaVuSans.ttf`,
//! Bitstream Vera licence, see `assets/fonts/DejaVuSans-LICENSE.txt`), so plotting needs no
//! font or fontconfig on the machine.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use super::fit::TransientFit;
use super::frame::{draw_frame, draw_legend, legend_shape, padded, Dash, Entry, Fonts, Frame};
use super::frame::{Marker, Sample};
use super::text::{self, Mode, Place};

/// DejaVu Sans 2.37 (Debian's fonts-dejavu-core), unmodified.
pub(crate) static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Number of points on which a fitted curve is drawn.
const CURVE_POINTS: usize = 400;

/// One series of the plot: the sampled D(t/t*) and, optionally, its fit.
#[derive(Debug, Clone, PartialEq)]
pub struct DeformationSeries {
    /// Legend entry, e.g. "Bq = 10".
    pub label: String,
    /// Times in units of t*.
    pub times: Vec<f64>,
    /// Taylor deformation D at those times.
    pub values: Vec<f64>,
    /// Drawn as a line over the sampled time range when present.
    pub fit: Option<TransientFit>,
    /// Why the fit is not to be trusted, or why there is none; None for a trusted fit.
    pub note: Option<String>,
}

/// Size and title of the figure.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotOptions {
    /// Width and height in pixels (PNG) or user units (SVG).
    pub size: (u32, u32),
    pub title: Option<String>,
}

impl Default for PlotOptions {
    fn default() -> Self {
        Self {
            size: (960, 600),
            title: None,
        }
    }
}

/// The files written by [`plot_deformation`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlotFiles {
    pub png: PathBuf,
    pub svg: PathBuf,
}

/// Why a plot could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("nothing to plot: no series given")]
    NoSeries,
    #[error("series {index} ({label:?}) has no samples")]
    EmptySeries { index: usize, label: String },
    #[error("series {index} ({label:?}): {times} times but {values} values")]
    LengthMismatch {
        index: usize,
        label: String,
        times: usize,
        values: usize,
    },
    #[error("series {index} ({label:?}) has a non-finite sample")]
    NonFinite { index: usize, label: String },
    #[error("the embedded font could not be loaded")]
    Font,
    #[error("drawing {path}: {message}")]
    Draw { path: PathBuf, message: String },
}

/// Plots D against t/t* for every series into `{path_stem}.png` and `{path_stem}.svg`
/// (the extensions are appended, so a stem may contain dots), with default [`PlotOptions`].
pub fn plot_deformation(
    series: &[DeformationSeries],
    path_stem: &Path,
) -> Result<PlotFiles, PlotError> {
    plot_deformation_with(series, path_stem, &PlotOptions::default())
}

/// [`plot_deformation`] with explicit size and title.
pub fn plot_deformation_with(
    series: &[DeformationSeries],
    path_stem: &Path,
    options: &PlotOptions,
) -> Result<PlotFiles, PlotError> {
    validate(series)?;
    ensure_font()?;
    let files = PlotFiles {
        png: with_suffix(path_stem, ".png"),
        svg: with_suffix(path_stem, ".svg"),
    };
    let draw_error = |path: &Path| {
        let path = path.to_path_buf();
        move |message: String| PlotError::Draw { path, message }
    };
    {
        let root = BitMapBackend::new(&files.png, options.size).into_drawing_area();
        draw(root, series, options, Mode::Glyphs).map_err(draw_error(&files.png))?;
    }
    {
        let root = SVGBackend::new(&files.svg, options.size).into_drawing_area();
        draw(root, series, options, Mode::Spans).map_err(draw_error(&files.svg))?;
    }
    Ok(files)
}

pub(crate) fn with_suffix(stem: &Path, suffix: &str) -> PathBuf {
    let mut name: OsString = stem.as_os_str().to_owned();
    name.push(suffix);
    PathBuf::from(name)
}

fn validate(series: &[DeformationSeries]) -> Result<(), PlotError> {
    if series.is_empty() {
        return Err(PlotError::NoSeries);
    }
    for (index, s) in series.iter().enumerate() {
        let label = s.label.clone();
        if s.times.len() != s.values.len() {
            return Err(PlotError::LengthMismatch {
                index,
                label,
                times: s.times.len(),
                values: s.values.len(),
            });
        }
        if s.times.is_empty() {
            return Err(PlotError::EmptySeries { index, label });
        }
        if s.times.iter().chain(&s.values).any(|v| !v.is_finite()) {
            return Err(PlotError::NonFinite { index, label });
        }
    }
    Ok(())
}

/// Registers the embedded font as plotters' "sans-serif" (its default family), once.
pub(crate) fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| register_font("sans-serif", FontStyle::Normal, DEJAVU_SANS).is_ok());
    if ok {
        Ok(())
    } else {
        Err(PlotError::Font)
    }
}

/// Tableau 10: distinguishable colours, cycled.
const PALETTE: [RGBColor; 10] = [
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
];

/// The colour of series `index`.
pub fn series_color(index: usize) -> (u8, u8, u8) {
    let c = PALETTE[index % PALETTE.len()];
    (c.0, c.1, c.2)
}

/// Sampled points of the fitted curve of a series over its time range.
fn fit_curve(s: &DeformationSeries) -> Option<Vec<(f64, f64)>> {
    let fit = s.fit.as_ref()?;
    let (t0, t1) = min_max(s.times.iter().copied());
    let points: Vec<(f64, f64)> = (0..CURVE_POINTS)
        .map(|i| {
            let t = t0 + (t1 - t0) * i as f64 / (CURVE_POINTS - 1) as f64;
            (t, fit.eval(t))
        })
        .filter(|(_, d)| d.is_finite())
        .collect();
    Some(points)
}

pub(crate) fn min_max(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    })
}

/// At most this many markers per series (every k-th sample beyond).
const MAX_MARKERS: usize = 80;

const FONTS: Fonts = Fonts {
    title: 17.0,
    label: 17.0,
    tick: 13.0,
    legend: 13.5,
};

/// `c` mixed with white: `amount` = 0 is `c`, 1 is white.
fn lighter(c: RGBColor, amount: f64) -> RGBColor {
    let m = |v: u8| (v as f64 + amount * (255.0 - v as f64)).round() as u8;
    RGBColor(m(c.0), m(c.1), m(c.2))
}

/// `value ± error` with the error to two significant digits and the value to the same place.
pub fn with_error(value: f64, error: f64) -> String {
    if !value.is_finite() {
        return "—".into();
    }
    if !error.is_finite() || error <= 0.0 {
        return format!("{value:.4} (no error estimate)");
    }
    if error >= 1e3 * value.abs().max(1e-300) || error >= 1e4 {
        return format!("{value:.3} ± {}", sci(error));
    }
    let d = (1.0 - error.log10().floor()).max(0.0) as usize;
    if d > 6 {
        return format!("{value:.6} ± {}", sci(error));
    }
    format!("{value:.d$} ± {error:.d$}")
}

/// m×10^e in markup ([`super::text`]), two significant digits.
fn sci(v: f64) -> String {
    super::frame::times_ten_to(v, 1)
}

/// Splits `text` into lines no wider than `width` pixels at `size`, at spaces.
fn wrap(text: &str, width: f64, size: f64) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        let trial = if line.is_empty() {
            word.to_string()
        } else {
            format!("{line} {word}")
        };
        if !line.is_empty() && text::width(&trial, size) > width {
            lines.push(std::mem::replace(&mut line, word.to_string()));
        } else {
            line = trial;
        }
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// The side panel's lines for one series: (markup, colour).
fn fit_lines(s: &DeformationSeries) -> Vec<(String, RGBColor)> {
    let dark = RGBColor(30, 30, 30);
    let mut out = Vec::new();
    match &s.fit {
        Some(f) => {
            out.push((
                format!("D\u{304} = {}", with_error(f.d_bar, f.d_bar_err)),
                dark,
            ));
            out.push((
                format!("t_{{L}} = {} t*", with_error(f.t_l, f.t_l_err)),
                dark,
            ));
            out.push((
                format!("ω = {} /t*", with_error(f.omega, f.omega_err)),
                dark,
            ));
            out.push((
                format!("rms residual {}", sci(f.residual_rms.max(1e-300))),
                RGBColor(90, 90, 90),
            ));
            match &s.note {
                None => out.push(("converged".into(), RGBColor(0, 110, 40))),
                Some(why) => out.push((format!("not converged: {why}"), RGBColor(190, 20, 20))),
            }
        }
        None => out.push((
            format!(
                "fit not done: {}",
                s.note.as_deref().unwrap_or("no fit given")
            ),
            RGBColor(190, 20, 20),
        )),
    }
    out
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    series: &[DeformationSeries],
    options: &PlotOptions,
    mode: Mode,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let curves: Vec<Option<Vec<(f64, f64)>>> = series.iter().map(fit_curve).collect();
    let (t_lo, t_hi) = min_max(series.iter().flat_map(|s| s.times.iter().copied()));
    let (d_lo, d_hi) = min_max(
        series
            .iter()
            .flat_map(|s| s.values.iter().copied())
            .chain(curves.iter().flatten().flatten().map(|&(_, d)| d)),
    );
    let (x0, x1) = padded(t_lo, t_hi, false);
    let (y0, y1) = padded(d_lo, d_hi, true);

    root.fill(&WHITE).map_err(err)?;
    let (w, _) = root.dim_in_pixel();
    let side = (0.3 * w as f64).clamp(220.0, 320.0) as u32;
    let (plot_area, side_area) = root.split_horizontally(w.saturating_sub(side));
    let frame = Frame {
        title: options.title.as_deref().unwrap_or(""),
        x_label: "t/t*",
        y_label: "D",
        x: (x0, x1),
        y: (y0, y1),
        below: 0.0,
    };
    let drawn = draw_frame(&plot_area, mode, &frame, &FONTS)?;
    let mut chart = ChartBuilder::on(&drawn.plot)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    for (index, (s, curve)) in series.iter().zip(&curves).enumerate() {
        let color = PALETTE[index % PALETTE.len()];
        let pale = lighter(color, 0.55);
        let samples = s.times.iter().copied().zip(s.values.iter().copied());
        chart
            .draw_series(LineSeries::new(samples.clone(), pale.stroke_width(1)))
            .map_err(err)?;
        let stride = s.times.len().div_ceil(MAX_MARKERS).max(1);
        chart
            .draw_series(
                samples
                    .step_by(stride)
                    .map(|p| Circle::new(p, 3, color.stroke_width(1))),
            )
            .map_err(err)?;
        if let Some(points) = curve {
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied(),
                    color.stroke_width(2),
                ))
                .map_err(err)?;
        }
    }

    // The side panel: legend, then per series the fitted values.
    let (sw, _) = side_area.dim_in_pixel();
    let width = sw as f64 - 16.0;
    let mut y = drawn.plot_rect.1;
    for (index, s) in series.iter().enumerate() {
        let color = PALETTE[index % PALETTE.len()];
        let label = if s.label.is_empty() {
            format!("series {}", index + 1)
        } else {
            s.label.clone()
        };
        let mut entries = vec![Entry {
            label: format!("{label}, data"),
            sample: Sample {
                line: Some((lighter(color, 0.55), Dash::Solid, 1)),
                marker: Some((Marker::Circle, None, color)),
            },
        }];
        if s.fit.is_some() {
            entries.push(Entry {
                label: "fit D\u{304}[1 − exp(−t/t_{L}) cos ωt]".into(),
                sample: Sample {
                    line: Some((color, Dash::Solid, 2)),
                    marker: None,
                },
            });
        }
        draw_legend(&side_area, mode, &entries, (0, y), width, FONTS.legend)?;
        y += legend_shape(&entries, width, FONTS.legend).2 as i32 + 4;
        for (line, colour) in fit_lines(s) {
            for part in wrap(&line, width - 8.0, FONTS.legend) {
                text::draw(
                    &side_area,
                    mode,
                    &part,
                    FONTS.legend,
                    &colour,
                    (8, y),
                    Place::LEFT_TOP,
                )?;
                y += (1.45 * FONTS.legend) as i32;
            }
        }
        y += 14;
    }
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::fit::{fit_transient, transient_model};

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("capsflow-plot-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// Three Bq-like series with their fits, as in the paper's Fig. 2.
    fn fig2_series() -> Vec<DeformationSeries> {
        [(0.25, 0.6, 0.3), (0.21, 1.5, 0.8), (0.18, 3.0, 1.1)]
            .iter()
            .zip(["Bq = 0", "Bq = 10", "Bq = 50"])
            .map(|(&(d, tl, w), label)| {
                let times: Vec<f64> = (0..60).map(|k| 0.25 * k as f64).collect();
                let values: Vec<f64> = times
                    .iter()
                    .map(|&t| transient_model(t, d, tl, w))
                    .collect();
                let fit = Some(fit_transient(&times, &values).unwrap());
                DeformationSeries {
                    label: label.to_string(),
                    times,
                    values,
                    fit,
                    note: None,
                }
            })
            .collect()
    }

    /// Polylines of colour `(r, g, b)` and stroke width `width`.
    fn svg_polylines(svg: &str, (r, g, b): (u8, u8, u8), width: u32) -> usize {
        let stroke = format!("stroke=\"#{r:02X}{g:02X}{b:02X}\"");
        let width = format!("stroke-width=\"{width}\"");
        svg.split("<polyline")
            .skip(1)
            .map(|el| el.split('>').next().unwrap_or(""))
            .filter(|head| head.contains(&stroke) && head.contains(&width))
            .count()
    }

    /// The text of all text elements, concatenated.
    fn svg_text(svg: &str) -> String {
        svg.split("<text")
            .skip(1)
            .filter_map(|el| el.split_once('>'))
            .map(|(_, rest)| {
                rest.split("</text>")
                    .next()
                    .unwrap_or("")
                    .trim()
                    .to_string()
            })
            .collect()
    }

    fn pale(i: usize) -> (u8, u8, u8) {
        let c = lighter(PALETTE[i % PALETTE.len()], 0.55);
        (c.0, c.1, c.2)
    }

    #[test]
    fn analysis_plot_writes_png_and_svg() {
        let dir = scratch("fig2");
        let series = fig2_series();
        let options = PlotOptions {
            size: (640, 480),
            title: Some("Ca = 0.2".into()),
        };
        let files = plot_deformation_with(&series, &dir.join("d_vs_t.fit"), &options).unwrap();
        assert_eq!(files.png, dir.join("d_vs_t.fit.png"));
        assert_eq!(files.svg, dir.join("d_vs_t.fit.svg"));

        // PNG: signature, IHDR with the requested size, and every series' colour drawn.
        let bytes = std::fs::read(&files.png).unwrap();
        assert_eq!(bytes[..8], PNG_SIGNATURE);
        assert_eq!(&bytes[12..16], b"IHDR");
        let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let height = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((width, height), (640, 480));
        let decoder = png::Decoder::new(std::io::Cursor::new(&bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        let pixels = &buf[..info.buffer_size()];
        for i in 0..series.len() {
            let (r, g, b) = series_color(i);
            let count = pixels
                .chunks_exact(3)
                .filter(|p| p[0] == r && p[1] == g && p[2] == b)
                .count();
            assert!(count > 200, "series {i}: {count} pixels of its colour");
        }
        // Text was rendered (dark pixels beyond the axes alone).
        let dark = pixels
            .chunks_exact(3)
            .filter(|p| p.iter().all(|&c| c < 60))
            .count();
        assert!(dark > 1000, "{dark} dark pixels");

        // SVG: a document with, per series, the fit's thick line and its legend sample, the
        // data as a thin pale line (and its legend sample) with hollow circles, the axis
        // labels, legend entries and fitted values as text.
        let svg = std::fs::read_to_string(&files.svg).unwrap();
        assert!(svg.contains("<svg"));
        for (i, s) in series.iter().enumerate() {
            assert_eq!(svg_polylines(&svg, series_color(i), 2), 2, "series {i}");
            assert_eq!(svg_polylines(&svg, pale(i), 1), 2, "series {i}");
            assert!(svg.contains(&s.label), "legend entry {:?}", s.label);
            let f = s.fit.unwrap();
            // (Compared without spaces: a long line wraps in the side panel.)
            let squeeze = |t: &str| t.split_whitespace().collect::<String>();
            let shown = squeeze(&svg_text(&svg));
            let d_bar = text::plain(&format!("D = {}", with_error(f.d_bar, f.d_bar_err)));
            assert!(shown.contains(&squeeze(&d_bar)), "{d_bar} on the figure");
            let t_l = text::plain(&format!("tL = {} t*", with_error(f.t_l, f.t_l_err)));
            assert!(shown.contains(&squeeze(&t_l)), "{t_l} on the figure");
        }
        assert_eq!(svg.matches("\nconverged\n").count(), 3);
        let circles = svg.matches("<circle").count();
        assert!(circles >= 3 * 60, "{circles} circles");
        let text_lines: Vec<&str> = svg.lines().map(str::trim).collect();
        assert!(
            text_lines.contains(&"t/t*") && text_lines.contains(&"D"),
            "axis labels"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn analysis_plot_series_without_fit_has_markers_only() {
        let dir = scratch("nofit");
        let mut series = fig2_series();
        series[1].fit = None;
        series[1].note = Some("too few samples".into());
        series[2].note = Some("t_L exceeds the run".into());
        let files = plot_deformation(&series, &dir.join("d")).unwrap();
        let svg = std::fs::read_to_string(&files.svg).unwrap();
        assert_eq!(svg_polylines(&svg, series_color(0), 2), 2);
        assert_eq!(svg_polylines(&svg, series_color(1), 2), 0);
        assert_eq!(svg_polylines(&svg, series_color(2), 2), 2);
        // Why there is no fit, or why it is not trusted, is on the figure.
        assert!(svg.contains("fit not done: too few samples"));
        assert!(svg.contains("not converged: t_L exceeds the run"));
        assert_eq!(svg.matches("\nconverged\n").count(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn values_carry_their_errors_to_two_digits() {
        assert_eq!(with_error(0.29076, 7.3e-4), "0.29076 ± 0.00073");
        assert_eq!(with_error(2.2767, 0.0092), "2.2767 ± 0.0092");
        assert_eq!(with_error(12.345, 1.5), "12.3 ± 1.5");
        assert_eq!(with_error(1234.5, 25.0), "1234 ± 25");
        assert_eq!(with_error(0.0005, 1e11), "0.001 ± 1.0×10^{11}");
        assert_eq!(with_error(0.3, f64::NAN), "0.3000 (no error estimate)");
    }

    #[test]
    fn analysis_plot_rejects_bad_series() {
        let dir = scratch("bad");
        let stem = dir.join("d");
        assert!(matches!(
            plot_deformation(&[], &stem),
            Err(PlotError::NoSeries)
        ));
        let mut s = fig2_series().remove(0);
        s.values.pop();
        assert!(matches!(
            plot_deformation(&[s.clone()], &stem),
            Err(PlotError::LengthMismatch { index: 0, .. })
        ));
        s.times.clear();
        s.values.clear();
        assert!(matches!(
            plot_deformation(&[s], &stem),
            Err(PlotError::EmptySeries { index: 0, .. })
        ));
        let mut s = fig2_series().remove(0);
        s.values[3] = f64::NAN;
        assert!(matches!(
            plot_deformation(&[s], &stem),
            Err(PlotError::NonFinite { index: 0, .. })
        ));
        // A directory that does not exist: an error naming the file, not a panic.
        let missing = dir.join("no/such/dir/d");
        match plot_deformation(&fig2_series(), &missing) {
            Err(PlotError::Draw { path, .. }) => assert_eq!(path, dir.join("no/such/dir/d.png")),
            other => panic!("expected a draw error, got {other:?}"),
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
