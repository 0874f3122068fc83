//! Plot of the deformation D against t/t*: samples as markers and the transient fit
//! ([`super::fit`]) as a line, one colour per series, as in Fig. 2 of Guglietta et al. (2023)
//! (a single capsule at Ca = 0.2 for several Bq). Written as PNG and SVG with `plotters`.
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

/// DejaVu Sans 2.37 (Debian's fonts-dejavu-core), unmodified.
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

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
            size: (800, 600),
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
        draw(root, series, options).map_err(draw_error(&files.png))?;
    }
    {
        let root = SVGBackend::new(&files.svg, options.size).into_drawing_area();
        draw(root, series, options).map_err(draw_error(&files.svg))?;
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

/// Axis range with a margin, never empty.
pub(crate) fn padded(lo: f64, hi: f64, include_zero: bool) -> (f64, f64) {
    let (lo, hi) = if include_zero {
        (lo.min(0.0), hi.max(0.0))
    } else {
        (lo, hi)
    };
    let width = hi - lo;
    if width > 0.0 {
        (lo - 0.02 * width, hi + 0.06 * width)
    } else {
        let pad = 0.5 * lo.abs().max(1.0);
        (lo - pad, hi + pad)
    }
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    series: &[DeformationSeries],
    options: &PlotOptions,
) -> Result<(), String> {
    let curves: Vec<Option<Vec<(f64, f64)>>> = series.iter().map(fit_curve).collect();
    let (t_lo, t_hi) = min_max(series.iter().flat_map(|s| s.times.iter().copied()));
    let (d_lo, d_hi) = min_max(
        series
            .iter()
            .flat_map(|s| s.values.iter().copied())
            .chain(curves.iter().flatten().flatten().map(|&(_, d)| d)),
    );
    let (x0, x1) = padded(t_lo, t_hi, t_lo >= 0.0);
    let (y0, y1) = padded(d_lo, d_hi, true);

    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(70);
    if let Some(title) = &options.title {
        builder.caption(title, ("sans-serif", 22));
    }
    let mut chart = builder
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("t/t*")
        .y_desc("D")
        .axis_desc_style(("sans-serif", 18))
        .label_style(("sans-serif", 14))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|e| e.to_string())?;

    for (index, (s, curve)) in series.iter().zip(&curves).enumerate() {
        let color = PALETTE[index % PALETTE.len()];
        let markers = chart
            .draw_series(
                s.times
                    .iter()
                    .zip(&s.values)
                    .map(move |(&t, &d)| Circle::new((t, d), 3, color.stroke_width(1))),
            )
            .map_err(|e| e.to_string())?;
        let label = if s.label.is_empty() {
            format!("series {}", index + 1)
        } else {
            s.label.clone()
        };
        markers.label(label);
        if curve.is_some() {
            markers.legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (20, 0)], color.stroke_width(2))
                    + Circle::new((10, 0), 3, color.stroke_width(1))
            });
        } else {
            markers.legend(move |(x, y)| {
                EmptyElement::at((x, y)) + Circle::new((10, 0), 3, color.stroke_width(1))
            });
        }
        if let Some(points) = curve {
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied(),
                    color.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?;
        }
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())?;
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
                }
            })
            .collect()
    }

    fn svg_polylines_with_stroke(svg: &str, (r, g, b): (u8, u8, u8)) -> usize {
        let stroke = format!("stroke=\"#{r:02X}{g:02X}{b:02X}\"");
        svg.split("<polyline")
            .skip(1)
            .filter(|el| el.split('>').next().unwrap_or("").contains(&stroke))
            .count()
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

        // SVG: a document with, per series, the fit's line and its legend line, markers as
        // circles, the axis labels and legend entries as text.
        let svg = std::fs::read_to_string(&files.svg).unwrap();
        assert!(svg.contains("<svg"));
        for (i, s) in series.iter().enumerate() {
            assert_eq!(
                svg_polylines_with_stroke(&svg, series_color(i)),
                2,
                "series {i}"
            );
            assert!(svg.contains(&s.label), "legend entry {:?}", s.label);
        }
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
        let files = plot_deformation(&series, &dir.join("d")).unwrap();
        let svg = std::fs::read_to_string(&files.svg).unwrap();
        assert_eq!(svg_polylines_with_stroke(&svg, series_color(0)), 2);
        assert_eq!(svg_polylines_with_stroke(&svg, series_color(1)), 0);
        assert_eq!(svg_polylines_with_stroke(&svg, series_color(2)), 2);
        std::fs::remove_dir_all(&dir).unwrap();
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
