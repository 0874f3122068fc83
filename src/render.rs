//! Pictures of the membranes without ParaView (`capsflow render`, the paper's Figs. 3 and 7):
//! orthographic side views in the yz-plane (looking along −x) and the xz-plane (looking along
//! +y), side by side in one PNG. Each triangle is filled with one colour, Lambert-shaded with
//! its face normal (two-sided, so the mesh orientation does not matter) under a light from the
//! viewer's upper left, so wrinkles show as bands of light and shade; a z-buffer keeps the
//! nearest face of each pixel. Pixel centres inside a projected triangle are covered, so the
//! silhouette of a mesh is its exact projection at the image's resolution.
//!
//! Around the views: axes in lattice units, the walls (bars where they are in the frame, their
//! positions in words where they are not), the flow direction (the top wall moves in +x), and
//! t/t*, Ca, Bq and N. Faces are coloured per capsule in a suspension, uniformly for one
//! capsule, or by a face field of the snapshot (energy density, area ratio, invariants, mean
//! tension) through the viridis map with a colour bar. `--all` draws every snapshot over one
//! frame and colour range, and `--movie` joins those frames with `ffmpeg` when it is present.

use crate::analysis::frame;
use crate::analysis::text::{self, Mode, Place};
use crate::io::vtp_read::{read_surface, Surface};
use anyhow::{bail, Context, Result};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use std::path::{Path, PathBuf};

/// A side view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// Horizontal y, vertical z, looking along −x.
    Yz,
    /// Horizontal x, vertical z, looking along +y.
    Xz,
}

impl View {
    /// (horizontal axis, vertical axis, depth axis, sign: +1 where a larger depth coordinate
    /// is nearer the viewer).
    fn axes(self) -> (usize, usize, usize, f64) {
        match self {
            View::Yz => (1, 2, 0, 1.0),
            View::Xz => (0, 2, 1, -1.0),
        }
    }
    pub fn label(self) -> &'static str {
        match self {
            View::Yz => "yz-plane",
            View::Xz => "xz-plane",
        }
    }
}

/// The region of space a view shows: [lo, hi] in each coordinate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
}

impl Frame {
    /// The bounding box of the points with a margin of `margin` times the largest extent
    /// (at least one lattice spacing).
    pub fn around(points: &[[f64; 3]], margin: f64) -> Self {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if points.is_empty() {
            (lo, hi) = ([0.0; 3], [1.0; 3]);
        }
        let ext = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
        let m = (margin * ext).max(1.0);
        Self {
            lo: lo.map(|v| v - m),
            hi: hi.map(|v| v + m),
        }
    }
}

/// One rendered view: RGB pixels, which pixels the surface covers, and the mapping from
/// space (pixel (i, j) has its centre at h = h_lo + (i + ½)/scale, v = v_hi − (j + ½)/scale).
#[derive(Debug, Clone)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
    pub covered: Vec<bool>,
    /// Pixels per lattice spacing.
    pub scale: f64,
}

/// The membrane colour before shading (one capsule, or `--color uniform`).
const BASE: [f64; 3] = [222.0, 92.0, 74.0];
const BACKGROUND: [u8; 3] = [255, 255, 255];

/// The colour of capsule `id` in a suspension: the plots' Tableau 10 without its grey (which
/// would read as unshaded membrane), cycled.
fn capsule_colour(id: i64) -> [f64; 3] {
    const NOT_GREY: [usize; 9] = [0, 1, 2, 3, 4, 5, 6, 8, 9];
    let (r, g, b) = crate::analysis::plot::series_color(NOT_GREY[id.rem_euclid(9) as usize]);
    [r as f64, g as f64, b as f64]
}

/// The viridis colour map at nine evenly spaced knots (perceptually uniform, readable in grey
/// and by colour-blind readers), interpolated linearly between them.
const VIRIDIS: [[f64; 3]; 9] = [
    [68.0, 1.0, 84.0],
    [71.0, 44.0, 122.0],
    [59.0, 81.0, 139.0],
    [44.0, 113.0, 142.0],
    [33.0, 144.0, 141.0],
    [39.0, 173.0, 129.0],
    [92.0, 200.0, 99.0],
    [170.0, 220.0, 50.0],
    [253.0, 231.0, 37.0],
];

/// The colour map at `t` in [0, 1].
pub fn viridis(t: f64) -> [f64; 3] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let k = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - k as f64;
    [0, 1, 2].map(|c| VIRIDIS[k][c] + f * (VIRIDIS[k + 1][c] - VIRIDIS[k][c]))
}

/// How the faces are coloured.
#[derive(Debug, Clone, PartialEq)]
pub enum Colouring {
    /// One colour (the default for one capsule).
    Uniform,
    /// A colour per capsule (the default for a suspension).
    Capsule,
    /// A face field of the snapshot through the colour map, e.g. `energy_density`.
    Field(String),
}

impl Colouring {
    /// `uniform`, `capsule`, or the name of a face field.
    pub fn parse(text: &str) -> Self {
        match text {
            "uniform" => Colouring::Uniform,
            "capsule" => Colouring::Capsule,
            field => Colouring::Field(field.to_string()),
        }
    }
}

/// The range of a face field a colour bar shows: its 2nd to 98th percentile, so that a few
/// extreme faces do not wash out the rest.
pub fn field_range(values: &[f64]) -> Option<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    let (lo, hi) = (at(0.02), at(0.98));
    Some(if hi > lo {
        (lo, hi)
    } else {
        (
            lo - 0.5 * lo.abs().max(1e-12),
            hi + 0.5 * hi.abs().max(1e-12),
        )
    })
}

/// A colour bar: the field's name and the range its ends stand for.
pub type ColourBar = (String, f64, f64);

/// The base colour of every face, and for a field its name and the range shown (`range`, or
/// [`field_range`] of this surface).
pub fn face_colours(
    surface: &Surface,
    colouring: &Colouring,
    range: Option<(f64, f64)>,
) -> Result<(Vec<[f64; 3]>, Option<ColourBar>)> {
    let n = surface.triangles.len();
    match colouring {
        Colouring::Uniform => Ok((vec![BASE; n], None)),
        Colouring::Capsule => {
            let Some(ids) = &surface.capsule else {
                return Ok((vec![BASE; n], None));
            };
            let colours = surface
                .triangles
                .iter()
                .map(|t| capsule_colour(ids[t[0] as usize]))
                .collect();
            Ok((colours, None))
        }
        Colouring::Field(name) => {
            let Some(values) = surface.cell_field(name) else {
                let names: Vec<&str> = surface
                    .cell_fields
                    .iter()
                    .map(|(n, _)| n.as_str())
                    .collect();
                bail!(
                    "--color {name}: the snapshot has no face field of that name; use uniform, capsule{}{}",
                    if names.is_empty() { "" } else { " or one of " },
                    names.join(", ")
                );
            };
            let Some((lo, hi)) = range.or_else(|| field_range(values)) else {
                bail!("--color {name}: the field has no finite value");
            };
            let colours = values
                .iter()
                .map(|&v| viridis((v - lo) / (hi - lo)))
                .collect();
            Ok((colours, Some((name.clone(), lo, hi))))
        }
    }
}

/// Renders one view of `surface` over `frame`, `scale` pixels per lattice spacing, each face
/// in its colour of `colours` (one per triangle), shaded.
pub fn render_view(
    surface: &Surface,
    view: View,
    frame: &Frame,
    scale: f64,
    colours: &[[f64; 3]],
) -> Image {
    let (ha, va, da, sign) = view.axes();
    let width = ((frame.hi[ha] - frame.lo[ha]) * scale).ceil().max(1.0) as usize;
    let height = ((frame.hi[va] - frame.lo[va]) * scale).ceil().max(1.0) as usize;
    let mut rgb = vec![0u8; width * height * 3];
    for px in rgb.chunks_exact_mut(3) {
        px.copy_from_slice(&BACKGROUND);
    }
    let mut depth = vec![f64::NEG_INFINITY; width * height];
    let mut covered = vec![false; width * height];
    // Towards the viewer, then up and to the left: light from the upper left front.
    let mut light = [0.0; 3];
    light[da] = sign;
    light[va] = 0.6;
    light[ha] = -0.4;
    let ln = norm(light);
    let light = light.map(|v| v / ln);
    for (t, base) in surface.triangles.iter().zip(colours) {
        let p = t.map(|i| surface.points[i as usize]);
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let nn = norm(n);
        if nn == 0.0 {
            continue;
        }
        let lambert = (dot(n, light) / nn).abs();
        let shade = 0.22 + 0.78 * lambert;
        let colour = base.map(|c| (c * shade).round().clamp(0.0, 255.0) as u8);
        // Pixel coordinates (x right, y down) and depth (larger = nearer).
        let q: [[f64; 3]; 3] = p.map(|p| {
            [
                (p[ha] - frame.lo[ha]) * scale,
                (frame.hi[va] - p[va]) * scale,
                sign * p[da],
            ]
        });
        let area = edge(q[0], q[1], q[2]);
        if area == 0.0 {
            continue; // seen edge-on
        }
        let (xmin, xmax) = min_max(q.iter().map(|v| v[0]));
        let (ymin, ymax) = min_max(q.iter().map(|v| v[1]));
        let i0 = (xmin - 0.5).ceil().max(0.0) as usize;
        let j0 = (ymin - 0.5).ceil().max(0.0) as usize;
        let i1 = ((xmax - 0.5).floor() as i64).min(width as i64 - 1);
        let j1 = ((ymax - 0.5).floor() as i64).min(height as i64 - 1);
        if i1 < 0 || j1 < 0 {
            continue;
        }
        for j in j0..=j1 as usize {
            for i in i0..=i1 as usize {
                let c = [i as f64 + 0.5, j as f64 + 0.5, 0.0];
                let w = [
                    edge(q[1], q[2], c) / area,
                    edge(q[2], q[0], c) / area,
                    edge(q[0], q[1], c) / area,
                ];
                if w.iter().any(|&w| w < 0.0) {
                    continue;
                }
                let z = w[0] * q[0][2] + w[1] * q[1][2] + w[2] * q[2][2];
                let k = j * width + i;
                if z > depth[k] {
                    depth[k] = z;
                    covered[k] = true;
                    rgb[3 * k..3 * k + 3].copy_from_slice(&colour);
                }
            }
        }
    }
    Image {
        width,
        height,
        rgb,
        covered,
        scale,
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
/// Twice the signed area of (a, b, c) in the image plane.
fn edge(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}
fn min_max(v: impl Iterator<Item = f64>) -> (f64, f64) {
    v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    })
}

/// What the picture says besides the membranes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Caption {
    /// The first line, e.g. "t/t* = 2.00 (step 2700), Ca = 0.3, Bq = 10, N = 6".
    pub title: String,
    /// z of the bottom and top walls (the top one moves in +x, the bottom one in −x).
    pub walls: Option<[f64; 2]>,
}

/// Pixel sizes of the picture's margins.
const MARGIN_LEFT: usize = 62;
const MARGIN_GAP: usize = 78;
const MARGIN_TOP: usize = 64;
const MARGIN_BOTTOM: usize = 72;
const MARGIN_RIGHT: usize = 20;
const COLOUR_BAR: usize = 110;
const WALL: RGBColor = RGBColor(70, 70, 70);

/// Both side views next to each other (yz left, xz right, as in the paper), each `height`
/// pixels tall over the same frame, faces coloured by `colours` (one per triangle), with axes
/// in lattice units, the walls where they are in the frame, the flow direction, the caption's
/// title and, for a field (`bar`: name and range), a colour bar.
pub fn render_side_views(
    surface: &Surface,
    frame: &Frame,
    height: u32,
    colours: &[[f64; 3]],
    bar: Option<&ColourBar>,
    caption: &Caption,
) -> Result<(usize, usize, Vec<u8>)> {
    anyhow::ensure!(
        (16..=8192).contains(&height),
        "--height must be 16..=8192 pixels, got {height}"
    );
    anyhow::ensure!(
        colours.len() == surface.triangles.len(),
        "{} face colours for {} triangles",
        colours.len(),
        surface.triangles.len()
    );
    let frame = *frame;
    let scale = height as f64 / (frame.hi[2] - frame.lo[2]);
    let views = [View::Yz, View::Xz].map(|v| (v, render_view(surface, v, &frame, scale, colours)));
    let right = MARGIN_RIGHT + if bar.is_some() { COLOUR_BAR } else { 0 };
    let w = MARGIN_LEFT + views.iter().map(|(_, im)| im.width).sum::<usize>() + MARGIN_GAP + right;
    let view_h = views.iter().map(|(_, im)| im.height).max().unwrap_or(1);
    let h = MARGIN_TOP + view_h + MARGIN_BOTTOM;
    let mut rgb = vec![255u8; w * h * 3];
    let mut x0 = MARGIN_LEFT;
    let mut placed = Vec::new();
    for (v, im) in &views {
        for j in 0..im.height {
            let src = &im.rgb[3 * j * im.width..3 * (j + 1) * im.width];
            let at = 3 * ((MARGIN_TOP + j) * w + x0);
            rgb[at..at + src.len()].copy_from_slice(src);
        }
        placed.push((*v, x0, im.width, im.height));
        x0 += im.width + MARGIN_GAP;
    }
    annotate(&mut rgb, (w, h), &frame, scale, &placed, bar, caption)?;
    Ok((w, h, rgb))
}

/// Draws axes, walls, flow direction, title and colour bar over the composed views.
fn annotate(
    rgb: &mut [u8],
    (w, h): (usize, usize),
    frame: &Frame,
    scale: f64,
    placed: &[(View, usize, usize, usize)],
    bar: Option<&ColourBar>,
    caption: &Caption,
) -> Result<()> {
    crate::analysis::plot::ensure_font().map_err(|e| anyhow::anyhow!("{e}"))?;
    let root = BitMapBackend::with_buffer(rgb, (w as u32, h as u32)).into_drawing_area();
    let mode = Mode::Glyphs;
    let e = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing the annotations: {e}");
    let s = |r: Result<(), String>| r.map_err(|m| anyhow::anyhow!("drawing the annotations: {m}"));
    let line = |a: (i32, i32), b: (i32, i32), c: &RGBColor, width: u32| {
        root.draw(&PathElement::new(vec![a, b], c.stroke_width(width)))
    };
    let top = MARGIN_TOP as i32;
    s(text::draw(
        &root,
        mode,
        &caption.title,
        17.0,
        &BLACK,
        (MARGIN_LEFT as i32, 8),
        Place::LEFT_TOP,
    ))?;
    for &(view, x0, vw, vh) in placed {
        let (ha, va, _, _) = view.axes();
        let (x0, vw, vh) = (x0 as i32, vw as i32, vh as i32);
        let grey = RGBColor(150, 150, 150);
        root.draw(&Rectangle::new(
            [(x0 - 1, top - 1), (x0 + vw, top + vh)],
            grey.stroke_width(1),
        ))
        .map_err(e)?;
        // Ticks in lattice units along both axes.
        let axis = ["x", "y", "z"];
        let ht = frame::ticks(frame.lo[ha], frame.hi[ha], 6);
        for &v in &ht.values {
            let x = x0 + ((v - frame.lo[ha]) * scale) as i32;
            line((x, top + vh), (x, top + vh + 5), &BLACK, 1).map_err(e)?;
            s(text::draw(
                &root,
                mode,
                &ht.label(v),
                12.0,
                &BLACK,
                (x, top + vh + 7),
                Place::CENTER_TOP,
            ))?;
        }
        s(text::draw(
            &root,
            mode,
            &format!("{}/Δx", axis[ha]),
            14.0,
            &BLACK,
            (x0 + vw / 2, top + vh + 27),
            Place::CENTER_TOP,
        ))?;
        let vt = frame::ticks(frame.lo[va], frame.hi[va], 6);
        for &v in &vt.values {
            let y = top + ((frame.hi[va] - v) * scale) as i32;
            line((x0 - 6, y), (x0 - 1, y), &BLACK, 1).map_err(e)?;
            s(text::draw(
                &root,
                mode,
                &vt.label(v),
                12.0,
                &BLACK,
                (x0 - 8, y),
                Place::RIGHT_CENTER,
            ))?;
        }
        s(text::draw(
            &root,
            mode,
            &format!("{}/Δx", axis[va]),
            14.0,
            &BLACK,
            (x0 - 48, top + vh / 2),
            Place::UPWARD,
        ))?;
        // The walls, where they are in the frame, as bars along the view.
        let mut shown = Vec::new();
        if let Some(walls) = caption.walls {
            for (k, z) in walls.into_iter().enumerate() {
                if z >= frame.lo[2] - 1e-9 && z <= frame.hi[2] + 1e-9 {
                    let y = top + ((frame.hi[2] - z) * scale).round() as i32;
                    let y = y.clamp(top, top + vh - 1);
                    root.draw(&Rectangle::new(
                        [(x0, y - 2), (x0 + vw - 1, y + 2)],
                        WALL.filled(),
                    ))
                    .map_err(e)?;
                    shown.push(k);
                }
            }
        }
        // The flow direction above the view: the top wall moves in +x, the bottom one in −x.
        let y = top - 16;
        match view {
            View::Xz => {
                let (a, b) = (x0, x0 + 36);
                line((a, y), (b, y), &BLACK, 2).map_err(e)?;
                root.draw(&Polygon::new(
                    vec![(b + 6, y), (b - 2, y - 5), (b - 2, y + 5)],
                    BLACK.filled(),
                ))
                .map_err(e)?;
                s(text::draw(
                    &root,
                    mode,
                    "shear flow: top wall +x, bottom wall −x",
                    13.0,
                    &BLACK,
                    (b + 14, y),
                    Place::LEFT_CENTER,
                ))?;
            }
            View::Yz => {
                // ⊙: towards the viewer (+x), drawn as a circle with a dot.
                root.draw(&Circle::new((x0 + 8, y), 7, BLACK.stroke_width(2)))
                    .map_err(e)?;
                root.draw(&Circle::new((x0 + 8, y), 2, BLACK.filled()))
                    .map_err(e)?;
                s(text::draw(
                    &root,
                    mode,
                    "flow out of the page (+x) above the middle",
                    13.0,
                    &BLACK,
                    (x0 + 22, y),
                    Place::LEFT_CENTER,
                ))?;
            }
        }
        if let (Some(walls), true) = (caption.walls, shown.len() < 2) {
            let note = format!(
                "walls at z = {} and {}{}",
                fmt_z(walls[0]),
                fmt_z(walls[1]),
                if shown.is_empty() {
                    " (out of view)"
                } else {
                    " (one out of view)"
                }
            );
            s(text::draw(
                &root,
                mode,
                &note,
                12.0,
                &RGBColor(90, 90, 90),
                (x0 + vw, top + vh + 48),
                Place {
                    h: HPos::Right,
                    v: VPos::Top,
                    upward: false,
                },
            ))?;
        }
    }
    if let (Some((name, lo, hi)), Some(&(_, x0, vw, vh))) = (bar, placed.last()) {
        let bx = (x0 + vw + MARGIN_GAP / 3) as i32;
        let vh = vh as i32;
        for j in 0..vh {
            let c = viridis(1.0 - j as f64 / (vh - 1).max(1) as f64);
            let c = RGBColor(c[0] as u8, c[1] as u8, c[2] as u8);
            line((bx, top + j), (bx + 16, top + j), &c, 1).map_err(e)?;
        }
        root.draw(&Rectangle::new(
            [(bx, top), (bx + 16, top + vh - 1)],
            BLACK.stroke_width(1),
        ))
        .map_err(e)?;
        let t = frame::ticks(*lo, *hi, 5);
        for &v in &t.values {
            let y = top + ((hi - v) / (hi - lo) * (vh - 1) as f64) as i32;
            line((bx + 16, y), (bx + 21, y), &BLACK, 1).map_err(e)?;
            s(text::draw(
                &root,
                mode,
                &t.label(v),
                12.0,
                &BLACK,
                (bx + 24, y),
                Place::LEFT_CENTER,
            ))?;
        }
        s(text::draw(
            &root,
            mode,
            name,
            13.0,
            &BLACK,
            (bx - 6, top - 16),
            Place::LEFT_CENTER,
        ))?;
    }
    root.present().map_err(e)?;
    Ok(())
}

fn fmt_z(z: f64) -> String {
    format!("{z:.1}").replace('-', "−")
}

/// Writes 8-bit RGB pixels as a PNG.
pub fn write_png(path: &Path, w: usize, h: usize, rgb: &[u8]) -> Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc
        .write_header()
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .write_image_data(rgb)
        .with_context(|| format!("writing {}", path.display()))?;
    writer
        .finish()
        .with_context(|| format!("writing {}", path.display()))
}

/// Moves each capsule (its points by the `capsule` array) by whole box lengths in x and y so
/// that its centroid lies in the box: node positions are unwrapped (a capsule keeps a
/// continuous shape across the periodic boundary), so capsules advected by the shear leave the
/// box; the picture of a suspension shows them where the periodic box has them.
pub fn wrap_capsules(s: &mut Surface, size: [f64; 3]) {
    let Some(ids) = &s.capsule else { return };
    let mut sums: std::collections::BTreeMap<i64, ([f64; 2], usize)> = Default::default();
    for (p, &c) in s.points.iter().zip(ids) {
        let e = sums.entry(c).or_insert(([0.0; 2], 0));
        e.0[0] += p[0];
        e.0[1] += p[1];
        e.1 += 1;
    }
    let shift: std::collections::BTreeMap<i64, [f64; 2]> = sums
        .into_iter()
        .map(|(c, (sum, n))| {
            let d = |k: usize| {
                let centre = sum[k] / n as f64;
                centre.rem_euclid(size[k]) - centre
            };
            (c, [d(0), d(1)])
        })
        .collect();
    for (p, c) in s.points.iter_mut().zip(ids) {
        p[0] += shift[c][0];
        p[1] += shift[c][1];
    }
}

/// What a run folder's `config.resolved.toml` says about the picture: the lattice size, t* in
/// steps, Ca and Bq (each None where the file lacks it).
#[derive(Debug, Clone, Copy, Default)]
struct RunInfo {
    size: Option<[f64; 3]>,
    t_star: Option<f64>,
    ca: Option<f64>,
    bq: Option<f64>,
}

fn run_info(dir: &Path) -> RunInfo {
    let Some(t) = std::fs::read_to_string(dir.join("config.resolved.toml"))
        .ok()
        .and_then(|text| text.parse::<toml::Table>().ok())
    else {
        return RunInfo::default();
    };
    let get = |path: &[&str]| -> Option<f64> {
        let mut v = t.get(path[0])?;
        for k in &path[1..] {
            v = v.get(k)?;
        }
        v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
    };
    let size = t
        .get("input")
        .and_then(|i| i.get("domain"))
        .and_then(|d| d.get("size"))
        .and_then(|s| s.as_array())
        .and_then(|a| {
            let v: Vec<f64> = a
                .iter()
                .filter_map(|x| x.as_integer().map(|i| i as f64))
                .collect();
            (v.len() == 3 && v.iter().all(|&n| n > 0.0)).then(|| [v[0], v[1], v[2]])
        });
    RunInfo {
        size,
        t_star: get(&["derived", "capsule", "t_star"]).filter(|v| *v > 0.0),
        ca: get(&["effective", "capsule", "capillary"]),
        bq: get(&["effective", "capsule", "boussinesq"]),
    }
}

/// The membrane snapshots of a run folder: (step, file), oldest first.
pub fn snapshots(dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let vtk = dir.join("vtk");
    let entries =
        std::fs::read_dir(&vtk).with_context(|| format!("no snapshot folder {}", vtk.display()))?;
    let mut out = Vec::new();
    for e in entries {
        let e = e.with_context(|| format!("listing {}", vtk.display()))?;
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        // `membranes_<step>.vtp`, or `.pvtp` with per-rank pieces `membranes_<step>_r<k>.vtp`.
        let step = name
            .strip_prefix("membranes_")
            .and_then(|s| s.strip_suffix(".vtp").or_else(|| s.strip_suffix(".pvtp")))
            .and_then(|s| s.parse::<u64>().ok());
        if let Some(step) = step {
            out.push((step, e.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// How `render` draws: the height of each view, and the face colours ("auto": by capsule
/// in a suspension, uniform for one capsule).
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    pub height: u32,
    pub colouring: Option<Colouring>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            height: 600,
            colouring: None,
        }
    }
}

/// A snapshot read for drawing: the surface (wrapped into the box for a suspension), its
/// number of capsules, and the frame it is shown in alone.
struct Snapshot {
    step: u64,
    surface: Surface,
    capsules: usize,
    frame: Frame,
}

fn load(path: &Path, step: u64, info: &RunInfo) -> Result<Snapshot> {
    let mut surface = read_surface(path)?;
    anyhow::ensure!(
        !surface.triangles.is_empty(),
        "{} holds no triangles",
        path.display()
    );
    let capsules = surface.capsule.as_ref().map_or(1, |ids| {
        let mut u = ids.clone();
        u.sort();
        u.dedup();
        u.len()
    });
    let frame = match info.size {
        Some(size) if capsules > 1 => {
            wrap_capsules(&mut surface, size);
            Frame {
                lo: [-0.5, -0.5, -0.5],
                hi: [size[0] - 0.5, size[1] - 0.5, size[2] - 0.5],
            }
        }
        _ => Frame::around(&surface.points, 0.08),
    };
    Ok(Snapshot {
        step,
        surface,
        capsules,
        frame,
    })
}

/// Draws `snap` over `frame` into `out`; `range` fixes a field's colour range.
fn draw_snapshot(
    snap: &Snapshot,
    frame: &Frame,
    info: &RunInfo,
    options: &RenderOptions,
    range: Option<(f64, f64)>,
    out: &Path,
) -> Result<()> {
    let colouring = options.colouring.clone().unwrap_or(if snap.capsules > 1 {
        Colouring::Capsule
    } else {
        Colouring::Uniform
    });
    let (colours, bar) = face_colours(&snap.surface, &colouring, range)?;
    let mut title = match info.t_star {
        Some(t) => format!("t/t* = {:.2} (step {})", snap.step as f64 / t, snap.step),
        None => format!("step {}", snap.step),
    };
    for (name, v) in [("Ca", info.ca), ("Bq", info.bq)] {
        if let Some(v) = v {
            title.push_str(&format!(", {name} = {v}"));
        }
    }
    title.push_str(&format!(", N = {}", snap.capsules));
    let caption = Caption {
        title,
        walls: info.size.map(|s| [-0.5, s[2] - 0.5]),
    };
    let (w, h, rgb) = render_side_views(
        &snap.surface,
        frame,
        options.height,
        &colours,
        bar.as_ref(),
        &caption,
    )?;
    write_png(out, w, h, &rgb)
}

fn no_snapshots(dir: &Path) -> anyhow::Error {
    anyhow::anyhow!(
        "{} has no membrane snapshots (vtk/membranes_<step>.vtp or .pvtp); run with run.vtk_every > 0",
        dir.join("vtk").display()
    )
}

/// `capsflow render DIR`: the side views of the snapshot of `step` (default the newest) into
/// `out` (default `DIR/membranes_<step>.png`); returns the file written. One capsule is shown
/// close up (its bounding box with a margin); several are wrapped into the periodic box
/// ([`wrap_capsules`]) and shown in the whole box, walls at the top and bottom edges.
pub fn render_run(
    dir: &Path,
    step: Option<u64>,
    out: Option<&Path>,
    options: &RenderOptions,
) -> Result<PathBuf> {
    let snaps = snapshots(dir)?;
    let Some(last) = snaps.last() else {
        return Err(no_snapshots(dir));
    };
    let (step, path) = match step {
        None => last.clone(),
        Some(s) => match snaps.iter().find(|(k, _)| *k == s) {
            Some(found) => found.clone(),
            None => bail!(
                "no membrane snapshot of step {s} in {}: there are {} from step {} to {} ({})",
                dir.join("vtk").display(),
                snaps.len(),
                snaps[0].0,
                last.0,
                snaps
                    .iter()
                    .take(8)
                    .map(|(k, _)| k.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
                    + if snaps.len() > 8 { ", …" } else { "" }
            ),
        },
    };
    let info = run_info(dir);
    let snap = load(&path, step, &info)?;
    let out = out
        .map(PathBuf::from)
        .unwrap_or_else(|| dir.join(format!("membranes_{step:09}.png")));
    draw_snapshot(&snap, &snap.frame, &info, options, None, &out)?;
    Ok(out)
}

/// `capsflow render DIR --all`: a frame per snapshot, `folder/membranes_<step>.png`, all over
/// one frame (the union of the snapshots' frames) and, for a field, one colour range (the
/// union of their ranges), so that they play as a movie. Returns the files, oldest first.
pub fn render_all(dir: &Path, folder: &Path, options: &RenderOptions) -> Result<Vec<PathBuf>> {
    let snaps = snapshots(dir)?;
    if snaps.is_empty() {
        return Err(no_snapshots(dir));
    }
    let info = run_info(dir);
    let loaded: Vec<Snapshot> = snaps
        .iter()
        .map(|(step, path)| load(path, *step, &info))
        .collect::<Result<_>>()?;
    let mut frame = loaded[0].frame;
    for s in &loaded[1..] {
        for k in 0..3 {
            frame.lo[k] = frame.lo[k].min(s.frame.lo[k]);
            frame.hi[k] = frame.hi[k].max(s.frame.hi[k]);
        }
    }
    let range = match &options.colouring {
        Some(Colouring::Field(name)) => loaded
            .iter()
            .filter_map(|s| s.surface.cell_field(name).and_then(field_range))
            .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1))),
        _ => None,
    };
    std::fs::create_dir_all(folder).with_context(|| format!("creating {}", folder.display()))?;
    let mut out = Vec::new();
    for s in &loaded {
        let path = folder.join(format!("membranes_{:09}.png", s.step));
        draw_snapshot(s, &frame, &info, options, range, &path)?;
        out.push(path);
    }
    Ok(out)
}

/// The `ffmpeg` on PATH, if there is one.
fn find_ffmpeg() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join("ffmpeg"))
        .find(|p| p.is_file())
}

/// `capsflow render DIR --movie FILE`: the frames of [`render_all`] joined by `ffmpeg` into
/// an MP4 (H.264; or a GIF where FILE ends in `.gif`) at `fps` frames per second. Without
/// `ffmpeg` on PATH it says so; the frames stay either way.
pub fn make_movie(frames: &[PathBuf], movie: &Path, fps: u32) -> Result<()> {
    anyhow::ensure!((1..=120).contains(&fps), "--fps must be 1..=120, got {fps}");
    let folder = frames
        .first()
        .and_then(|f| f.parent())
        .context("no frames to join")?;
    let Some(ffmpeg) = find_ffmpeg() else {
        bail!(
            "--movie needs ffmpeg on PATH, and there is none; the {} frames are in {} (join them with any movie tool, or install ffmpeg and rerun)",
            frames.len(),
            folder.display()
        );
    };
    // ffmpeg's concat list: every frame for 1/fps s (the last repeated, as the format wants).
    let list = folder.join("frames.txt");
    let mut text = String::new();
    for f in frames.iter().chain(frames.last()) {
        let name = f
            .file_name()
            .and_then(|n| n.to_str())
            .context("a frame name")?;
        text.push_str(&format!("file '{name}'\nduration {}\n", 1.0 / fps as f64));
    }
    std::fs::write(&list, text).with_context(|| format!("writing {}", list.display()))?;
    let gif = movie.extension().is_some_and(|e| e == "gif");
    let filter = if gif {
        format!("fps={fps}")
    } else {
        // H.264 in yuv420p wants even sizes.
        "pad=ceil(iw/2)*2:ceil(ih/2)*2,format=yuv420p".to_string()
    };
    let status = std::process::Command::new(&ffmpeg)
        .args([
            "-y",
            "-loglevel",
            "error",
            "-f",
            "concat",
            "-safe",
            "0",
            "-i",
        ])
        .arg(&list)
        .args(["-vf", &filter, "-r", &fps.to_string()])
        .arg(movie)
        .status()
        .with_context(|| format!("starting {}", ffmpeg.display()))?;
    anyhow::ensure!(
        status.success(),
        "{} failed ({status}) joining the frames in {} into {}",
        ffmpeg.display(),
        folder.display(),
        movie.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::vtk::write_vtp;
    use crate::io::vtp_read::read_vtp;
    use crate::membrane::Mesh;

    fn uniform(s: &Surface) -> Vec<[f64; 3]> {
        face_colours(s, &Colouring::Uniform, None).unwrap().0
    }

    /// An ellipsoid of semi-axes (a, b, c) written by `write_vtp` and read back.
    fn ellipsoid(a: f64, b: f64, c: f64, centre: [f64; 3]) -> Surface {
        let m = Mesh::icosphere(16, 1.0, [0.0; 3]).unwrap();
        let points: Vec<[f64; 3]> = m
            .vertices
            .iter()
            .map(|p| {
                [
                    centre[0] + a * p[0],
                    centre[1] + b * p[1],
                    centre[2] + c * p[2],
                ]
            })
            .collect();
        let tris = m.faces.clone();
        let dir = std::env::temp_dir().join(format!("capsflow-render-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("e.vtp");
        write_vtp(&p, &points, &tris, &[], &[]).unwrap();
        let s = read_vtp(&p).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        s
    }

    /// A distributed snapshot: two pieces and their `.pvtp` read back as one surface, the
    /// second piece's triangles renumbered after the first's points, and listed as step 3.
    #[test]
    fn a_pvtp_snapshot_is_read_as_its_pieces_joined() {
        let dir = std::env::temp_dir().join(format!("capsflow-render-pvtp-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("vtk")).unwrap();
        let a = ellipsoid(3.0, 3.0, 3.0, [10.0, 10.0, 10.0]);
        let b = ellipsoid(2.0, 3.0, 4.0, [30.0, 10.0, 10.0]);
        let mut pieces = Vec::new();
        for (r, (s, id)) in [(&a, 4i64), (&b, 1)].into_iter().enumerate() {
            let ids = vec![id; s.points.len()];
            let cap = [crate::io::vtk::Array::I64 {
                name: "capsule",
                components: 1,
                data: &ids,
            }];
            let name = format!("membranes_000000003_r{r}.vtp");
            write_vtp(
                &dir.join("vtk").join(&name),
                &s.points,
                &s.triangles,
                &cap,
                &[],
            )
            .unwrap();
            pieces.push(name);
        }
        let master = dir.join("vtk/membranes_000000003.pvtp");
        crate::io::vtk::write_pvtp(&master, &pieces, &[], &[]).unwrap();
        let joined = read_surface(&master).unwrap();
        let n = a.points.len();
        assert_eq!(joined.points.len(), n + b.points.len());
        assert_eq!(joined.points[n], b.points[0]);
        assert_eq!(
            joined.triangles[a.triangles.len()],
            b.triangles[0].map(|v| v + n as u32)
        );
        let ids = joined.capsule.unwrap();
        assert_eq!((ids[0], ids[n]), (4, 1));
        assert_eq!(snapshots(&dir).unwrap(), vec![(3, master)]);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn render_run_frames_a_suspension_in_its_box_and_one_capsule_close_up() {
        let dir = std::env::temp_dir().join(format!("capsflow-render-run-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("vtk")).unwrap();
        std::fs::write(
            dir.join("config.resolved.toml"),
            "[input.domain]\nsize = [40, 20, 20]\n[derived.capsule]\nt_star = 5.0\n[effective.capsule]\ncapillary = 0.2\nboussinesq = 10.0\n",
        )
        .unwrap();
        let a = ellipsoid(3.0, 3.0, 3.0, [10.0, 10.0, 10.0]);
        let b = ellipsoid(3.0, 3.0, 3.0, [70.0, 10.0, 10.0]); // drifted one box length on
        let mut points = a.points.clone();
        points.extend(&b.points);
        let off = a.points.len() as u32;
        let mut tris = a.triangles.clone();
        tris.extend(b.triangles.iter().map(|t| t.map(|v| v + off)));
        let ids: Vec<i64> = (0..points.len())
            .map(|k| (k >= a.points.len()) as i64)
            .collect();
        let cap = [crate::io::vtk::Array::I64 {
            name: "capsule",
            components: 1,
            data: &ids,
        }];
        write_vtp(
            &dir.join("vtk/membranes_000000010.vtp"),
            &points,
            &tris,
            &cap,
            &[],
        )
        .unwrap();
        write_vtp(
            &dir.join("vtk/membranes_000000005.vtp"),
            &a.points,
            &a.triangles,
            &[],
            &[],
        )
        .unwrap();
        let info = run_info(&dir);
        assert_eq!(
            (info.size, info.t_star, info.ca, info.bq),
            (Some([40.0, 20.0, 20.0]), Some(5.0), Some(0.2), Some(10.0))
        );
        let options = RenderOptions {
            height: 200,
            colouring: None,
        };
        let read = |p: &Path| {
            let decoder =
                png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
            let mut reader = decoder.read_info().unwrap();
            let mut buf = vec![0; reader.output_buffer_size()];
            let frame = reader.next_frame(&mut buf).unwrap();
            buf.truncate(frame.buffer_size());
            (frame.width as usize, frame.height as usize, buf)
        };
        let margins = (
            MARGIN_LEFT + MARGIN_GAP + MARGIN_RIGHT,
            MARGIN_TOP + MARGIN_BOTTOM,
        );
        // The newest (step 10): both capsules in the 40 x 20 x 20 box at 10 px per spacing,
        // a colour each (capsule 0 blue, capsule 1 orange: shading keeps the channel order).
        let png = render_run(&dir, None, None, &options).unwrap();
        assert_eq!(png, dir.join("membranes_000000010.png"));
        let (w, h, rgb) = read(&png);
        assert_eq!((w, h), (200 + 400 + margins.0, 200 + margins.1));
        let count = |f: &dyn Fn(i32, i32, i32) -> bool| {
            rgb.chunks_exact(3)
                .filter(|p| f(p[0] as i32, p[1] as i32, p[2] as i32))
                .count()
        };
        let blue = count(&|r, g, b| b > r + 60 && b > g + 20);
        let orange = count(&|r, g, b| r > b + 100 && g > b + 40);
        assert!(
            blue > 1000 && orange > 1000,
            "{blue} blue, {orange} orange pixels"
        );
        // Uniform colour on request: no blue capsule.
        let uniform = RenderOptions {
            colouring: Some(Colouring::Uniform),
            ..options.clone()
        };
        let out = dir.join("uniform.png");
        render_run(&dir, None, Some(&out), &uniform).unwrap();
        let (_, _, u) = read(&out);
        let blue = u
            .chunks_exact(3)
            .filter(|p| p[2] as i32 > p[0] as i32 + 60)
            .count();
        assert_eq!(blue, 0);
        // Step 5: one capsule, close up (its 6-wide bounding box + 1 each side fills the height).
        let out = dir.join("one.png");
        render_run(&dir, Some(5), Some(&out), &options).unwrap();
        let (w, h, _) = read(&out);
        assert_eq!((w, h), (2 * 200 + margins.0, 200 + margins.1));
        // A face field the snapshot lacks: the error names the choices.
        let field = RenderOptions {
            colouring: Some(Colouring::parse("tension")),
            ..options.clone()
        };
        let e = render_run(&dir, None, None, &field)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--color tension") && e.contains("uniform, capsule"),
            "{e}"
        );
        let e = render_run(&dir, Some(7), None, &options)
            .unwrap_err()
            .to_string();
        assert!(e.contains("step 7") && e.contains("5, 10"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn face_fields_map_through_the_colour_map_over_their_robust_range() {
        let mut s = ellipsoid(3.0, 3.0, 3.0, [5.0, 5.0, 5.0]);
        let n = s.triangles.len();
        // A ramp over the faces, with one wild face that must not set the range.
        let mut v: Vec<f64> = (0..n).map(|k| k as f64 / (n - 1) as f64).collect();
        v[0] = 1e9;
        s.cell_fields.push(("energy_density".into(), v.clone()));
        let (lo, hi) = field_range(&v).unwrap();
        assert!(lo < 0.05 && hi > 0.95 && hi < 1.0, "{lo} {hi}");
        let (colours, bar) = face_colours(&s, &Colouring::parse("energy_density"), None).unwrap();
        let (name, blo, bhi) = bar.unwrap();
        assert_eq!((name.as_str(), blo, bhi), ("energy_density", lo, hi));
        assert_eq!(colours[n - 1], viridis(1.0));
        assert_eq!(colours[0], viridis(1.0), "clamped");
        assert_eq!(colours[1], viridis((v[1] - lo) / (hi - lo)));
        // A fixed range (a movie's) is used as given.
        let (colours, _) =
            face_colours(&s, &Colouring::parse("energy_density"), Some((0.0, 2.0))).unwrap();
        assert_eq!(colours[n - 1], viridis(0.5));
        // The colour map runs from dark violet to yellow.
        assert_eq!(viridis(0.0), [68.0, 1.0, 84.0]);
        assert_eq!(viridis(1.0), [253.0, 231.0, 37.0]);
    }

    #[test]
    fn capsules_that_left_the_box_are_wrapped_back_whole() {
        // Capsule 0 straddles x = 0 (centroid at 0.5), capsule 1 has drifted to x = 70 in a
        // 32-wide box and y = -3 in a 20-wide one.
        let mut s = Surface {
            points: vec![
                [-1.0, 5.0, 5.0],
                [2.0, 5.0, 5.0],
                [69.0, -3.0, 5.0],
                [71.0, -3.0, 5.0],
            ],
            triangles: vec![],
            capsule: Some(vec![0, 0, 1, 1]),
            cell_fields: Vec::new(),
        };
        wrap_capsules(&mut s, [32.0, 20.0, 10.0]);
        assert_eq!(s.points[0], [-1.0, 5.0, 5.0]);
        assert_eq!(s.points[1], [2.0, 5.0, 5.0]);
        assert_eq!(s.points[2], [5.0, 17.0, 5.0]);
        assert_eq!(s.points[3], [7.0, 17.0, 5.0]);
    }

    /// Covered area (in lattice units²) and the extents of the covered pixels.
    fn silhouette(im: &Image) -> (f64, f64, f64) {
        let n = im.covered.iter().filter(|&&c| c).count();
        let cols = (0..im.width).filter(|&i| (0..im.height).any(|j| im.covered[j * im.width + i]));
        let rows = (0..im.height).filter(|&j| (0..im.width).any(|i| im.covered[j * im.width + i]));
        let s = im.scale;
        (
            n as f64 / (s * s),
            cols.count() as f64 / s,
            rows.count() as f64 / s,
        )
    }

    #[test]
    fn silhouette_of_an_ellipsoid_is_its_projection() {
        let (a, b, c) = (9.0, 5.0, 4.0);
        let s = ellipsoid(a, b, c, [30.0, 20.0, 15.0]);
        let frame = Frame::around(&s.points, 0.1);
        let scale = 20.0;
        for (view, h, v) in [(View::Xz, a, c), (View::Yz, b, c)] {
            let im = render_view(&s, view, &frame, scale, &uniform(&s));
            let (area, width, height) = silhouette(&im);
            let exact = std::f64::consts::PI * h * v;
            let rel = area / exact - 1.0;
            eprintln!(
                "{view:?}: area {area:.3} vs πab {exact:.3} ({:+.2} %), extents {width:.2} x {height:.2} vs {} x {}",
                100.0 * rel,
                2.0 * h,
                2.0 * v
            );
            assert!(rel.abs() < 0.01, "{view:?}: area off by {rel:.4}");
            assert!((width - 2.0 * h).abs() < 0.1 && (height - 2.0 * v).abs() < 0.1);
            // Centred where the ellipsoid is (the frame's margin is symmetric).
            let idx: Vec<usize> = (0..im.covered.len()).filter(|&k| im.covered[k]).collect();
            let ci =
                idx.iter().map(|k| (k % im.width) as f64 + 0.5).sum::<f64>() / idx.len() as f64;
            assert!(
                (ci - im.width as f64 / 2.0).abs() < 1.0,
                "{view:?}: centre {ci}"
            );
            // Shaded: many grey levels, brightest towards the upper left.
            let mut shades: Vec<u8> = idx.iter().map(|k| im.rgb[3 * k]).collect();
            shades.sort();
            shades.dedup();
            assert!(shades.len() > 20, "{} shades", shades.len());
        }
    }

    #[test]
    fn side_views_compose_and_nearer_faces_win() {
        // Two spheres one behind the other along y: in the xz view only the nearer (smaller y)
        // one's shading shows, and both views are drawn next to each other with labels.
        let mut s = ellipsoid(3.0, 3.0, 3.0, [10.0, 5.0, 10.0]);
        let far = ellipsoid(3.0, 3.0, 3.0, [10.0, 20.0, 10.0]);
        let off = s.points.len() as u32;
        s.points.extend(&far.points);
        s.triangles
            .extend(far.triangles.iter().map(|t| t.map(|v| v + off)));
        let frame = Frame::around(&s.points, 0.1);
        let im = render_view(&s, View::Xz, &frame, 10.0, &uniform(&s));
        let near = ellipsoid(3.0, 3.0, 3.0, [10.0, 5.0, 10.0]);
        let alone = render_view(&near, View::Xz, &frame, 10.0, &uniform(&near));
        assert_eq!(im.rgb, alone.rgb);
        let caption = Caption::default();
        let (w, h, rgb) = render_side_views(&s, &frame, 200, &uniform(&s), None, &caption).unwrap();
        assert_eq!(rgb.len(), w * h * 3);
        assert!(h > 200 && w > 200);
        assert!(render_side_views(&s, &frame, 3, &uniform(&s), None, &caption).is_err());
    }
}
