//! Pictures of the membranes without ParaView (`capsflow render`, the paper's Figs. 3 and 7):
//! orthographic side views in the yz-plane (looking along −x) and the xz-plane (looking along
//! +y), side by side in one PNG. Each triangle is filled with one colour, Lambert-shaded with
//! its face normal (two-sided, so the mesh orientation does not matter) under a light from the
//! viewer's upper left, so wrinkles show as bands of light and shade; a z-buffer keeps the
//! nearest face of each pixel. Pixel centres inside a projected triangle are covered, so the
//! silhouette of a mesh is its exact projection at the image's resolution.

use crate::io::vtp_read::{read_surface, Surface};
use anyhow::{bail, Context, Result};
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

/// The membrane colour before shading.
const BASE: [f64; 3] = [222.0, 92.0, 74.0];
const BACKGROUND: [u8; 3] = [255, 255, 255];

/// Renders one view of `surface` over `frame`, `scale` pixels per lattice spacing.
pub fn render_view(surface: &Surface, view: View, frame: &Frame, scale: f64) -> Image {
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
    for t in &surface.triangles {
        let p = t.map(|i| surface.points[i as usize]);
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let nn = norm(n);
        if nn == 0.0 {
            continue;
        }
        let lambert = (dot(n, light) / nn).abs();
        let shade = 0.22 + 0.78 * lambert;
        let colour = BASE.map(|c| (c * shade).round().clamp(0.0, 255.0) as u8);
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

/// Both side views next to each other (yz left, xz right, as in the paper), each `height`
/// pixels tall over the same frame, with a label under each.
pub fn render_side_views(
    surface: &Surface,
    frame: &Frame,
    height: u32,
) -> Result<(usize, usize, Vec<u8>)> {
    anyhow::ensure!(
        (16..=8192).contains(&height),
        "the view height must be 16..=8192 pixels, got {height}"
    );
    let frame = *frame;
    let scale = height as f64 / (frame.hi[2] - frame.lo[2]);
    let views = [View::Yz, View::Xz].map(|v| (v, render_view(surface, v, &frame, scale)));
    let gap = 12usize;
    let label_h = 28usize;
    let w = views.iter().map(|(_, im)| im.width).sum::<usize>() + 3 * gap;
    let h = views.iter().map(|(_, im)| im.height).max().unwrap_or(1) + 2 * gap + label_h;
    let mut rgb = vec![255u8; w * h * 3];
    let mut x0 = gap;
    let mut labels = Vec::new();
    for (v, im) in &views {
        for j in 0..im.height {
            let src = &im.rgb[3 * j * im.width..3 * (j + 1) * im.width];
            let at = 3 * ((gap + j) * w + x0);
            rgb[at..at + src.len()].copy_from_slice(src);
        }
        // A thin frame around each view.
        for i in x0..x0 + im.width {
            for j in [gap - 1, gap + im.height] {
                rgb[3 * (j * w + i)..3 * (j * w + i) + 3].copy_from_slice(&[160; 3]);
            }
        }
        for j in gap - 1..=gap + im.height {
            for i in [x0 - 1, x0 + im.width] {
                rgb[3 * (j * w + i)..3 * (j * w + i) + 3].copy_from_slice(&[160; 3]);
            }
        }
        labels.push((v.label(), x0 + im.width / 2));
        x0 += im.width + gap;
    }
    draw_labels(&mut rgb, w, h, &labels, h - label_h + 4)?;
    Ok((w, h, rgb))
}

/// Draws centred labels into an RGB buffer with the embedded font.
fn draw_labels(
    rgb: &mut [u8],
    w: usize,
    h: usize,
    labels: &[(&str, usize)],
    y: usize,
) -> Result<()> {
    use plotters::prelude::*;
    use plotters::style::text_anchor::{HPos, Pos, VPos};
    crate::analysis::plot::ensure_font().map_err(|e| anyhow::anyhow!("{e}"))?;
    let root = BitMapBackend::with_buffer(rgb, (w as u32, h as u32)).into_drawing_area();
    let style = TextStyle::from(("sans-serif", 18).into_font())
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Top));
    for (text, x) in labels {
        root.draw_text(text, &style, (*x as i32, y as i32))
            .map_err(|e| anyhow::anyhow!("drawing a label: {e}"))?;
    }
    root.present()
        .map_err(|e| anyhow::anyhow!("drawing labels: {e}"))?;
    Ok(())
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

/// The lattice size of a run folder, from its `config.resolved.toml`.
fn domain_size(dir: &Path) -> Option<[f64; 3]> {
    let text = std::fs::read_to_string(dir.join("config.resolved.toml")).ok()?;
    let t: toml::Table = text.parse().ok()?;
    let size = t.get("input")?.get("domain")?.get("size")?.as_array()?;
    let v: Vec<f64> = size
        .iter()
        .filter_map(|x| x.as_integer().map(|i| i as f64))
        .collect();
    (v.len() == 3 && v.iter().all(|&n| n > 0.0)).then(|| [v[0], v[1], v[2]])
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

/// `capsflow render DIR`: the side views of the snapshot of `step` (default the newest) into
/// `out` (default `DIR/membranes_<step>.png`); returns the file written. One capsule is shown
/// close up (its bounding box with a margin); several are wrapped into the periodic box
/// ([`wrap_capsules`]) and shown in the whole box, walls at the top and bottom edges.
pub fn render_run(
    dir: &Path,
    step: Option<u64>,
    out: Option<&Path>,
    height: u32,
) -> Result<PathBuf> {
    let snaps = snapshots(dir)?;
    let Some(last) = snaps.last() else {
        bail!(
            "{} has no membrane snapshots (vtk/membranes_<step>.vtp or .pvtp); run with run.vtk_every > 0",
            dir.join("vtk").display()
        );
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
    let mut surface = read_surface(&path)?;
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
    let frame = match domain_size(dir) {
        Some(size) if capsules > 1 => {
            wrap_capsules(&mut surface, size);
            Frame {
                lo: [-0.5, -0.5, -0.5],
                hi: [size[0] - 0.5, size[1] - 0.5, size[2] - 0.5],
            }
        }
        _ => Frame::around(&surface.points, 0.08),
    };
    let (w, h, rgb) = render_side_views(&surface, &frame, height)?;
    let out = out
        .map(PathBuf::from)
        .unwrap_or_else(|| dir.join(format!("membranes_{step:09}.png")));
    write_png(&out, w, h, &rgb)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::vtk::write_vtp;
    use crate::io::vtp_read::read_vtp;
    use crate::membrane::Mesh;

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
            "[input.domain]\nsize = [40, 20, 20]\n",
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
        // The newest (step 10): both capsules in the 40 x 20 x 20 box at 10 px per spacing.
        let png = render_run(&dir, None, None, 200).unwrap();
        assert_eq!(png, dir.join("membranes_000000010.png"));
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
        let info = decoder.read_info().unwrap().info().clone();
        assert_eq!(
            (info.width, info.height),
            (3 * 12 + 200 + 400, 200 + 2 * 12 + 28)
        );
        // Step 5: one capsule, close up (its 6-wide bounding box + 1 each side fills the height).
        let out = dir.join("one.png");
        render_run(&dir, Some(5), Some(&out), 200).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap()));
        let info = decoder.read_info().unwrap().info().clone();
        assert_eq!(
            (info.width, info.height),
            (3 * 12 + 2 * 200, 200 + 2 * 12 + 28)
        );
        let e = render_run(&dir, Some(7), None, 200)
            .unwrap_err()
            .to_string();
        assert!(e.contains("step 7") && e.contains("5, 10"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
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
            let im = render_view(&s, view, &frame, scale);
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
        let im = render_view(&s, View::Xz, &frame, 10.0);
        let near = ellipsoid(3.0, 3.0, 3.0, [10.0, 5.0, 10.0]);
        let alone = render_view(&near, View::Xz, &frame, 10.0);
        assert_eq!(im.rgb, alone.rgb);
        let (w, h, rgb) = render_side_views(&s, &frame, 200).unwrap();
        assert_eq!(rgb.len(), w * h * 3);
        assert!(h > 200 && w > 200);
        assert!(render_side_views(&s, &frame, 3).is_err());
    }
}
