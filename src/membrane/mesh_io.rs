//! Mesh files: readers for OFF, OBJ, STL (ASCII and binary) and PLY (ASCII and
//! binary_little_endian), writers for OFF and OBJ.
//!
//! Readers take bytes and return a [`Mesh`] or a [`MeshError::Parse`] naming the line (text) or
//! byte offset (binary) and what is wrong; they never panic, whatever the input, and never trust
//! a count from a header for an allocation. Polygons with more than three corners (OFF, OBJ, PLY)
//! are split into a fan of triangles around their first corner. STL stores each triangle with
//! its own corners, so vertices with bit-identical coordinates are merged.
//!
//! A raw reader does not validate; [`read_mesh_scaled`] validates ([`Mesh::validate`]), moves the
//! volume centroid to the given centre and scales the mesh so that its **equivalent radius**
//! (3V/4π)^{1/3} is the given R (not the largest distance from the centroid: a biconcave RBC
//! scaled this way has the volume of the sphere of radius R).

use super::mesh::{Mesh, MeshError};
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

fn perr(format: &'static str, location: impl ToString, message: impl ToString) -> MeshError {
    MeshError::Parse {
        format,
        location: location.to_string(),
        message: message.to_string(),
    }
}

/// Reads a mesh file, choosing the format from the extension (`.off`, `.obj`, `.stl`, `.ply`,
/// case-insensitive). No validation, no scaling.
pub fn read_mesh(path: impl AsRef<Path>) -> Result<Mesh, MeshError> {
    let path = path.as_ref();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    let reader: fn(&[u8]) -> Result<Mesh, MeshError> = match ext.as_str() {
        "off" => read_off,
        "obj" => read_obj,
        "stl" => read_stl,
        "ply" => read_ply,
        _ => return Err(MeshError::UnknownFormat(path.display().to_string())),
    };
    let bytes = std::fs::read(path).map_err(|source| MeshError::Io {
        path: path.display().to_string(),
        source,
    })?;
    reader(&bytes)
}

/// Reads a mesh file ([`read_mesh`]), validates it, centres its volume centroid on `centre` and
/// scales it to the equivalent radius `radius` ([`Mesh::normalised`]).
pub fn read_mesh_scaled(
    path: impl AsRef<Path>,
    radius: f64,
    centre: [f64; 3],
) -> Result<Mesh, MeshError> {
    read_mesh(path)?.normalised(radius, centre)
}

/// Lines of a text file with comments (from `comment` on) stripped, numbered from 1, blank
/// lines skipped.
fn text_lines<'a>(
    format: &'static str,
    bytes: &'a [u8],
    comment: char,
) -> Result<impl Iterator<Item = (usize, &'a str)>, MeshError> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        perr(
            format,
            format!("byte {}", e.valid_up_to()),
            "file is not valid UTF-8 text",
        )
    })?;
    Ok(text.lines().enumerate().filter_map(move |(i, l)| {
        let l = match l.find(comment) {
            Some(p) => &l[..p],
            None => l,
        }
        .trim();
        (!l.is_empty()).then_some((i + 1, l))
    }))
}

fn parse_f64(format: &'static str, line: usize, tok: Option<&str>) -> Result<f64, MeshError> {
    let tok = tok.ok_or_else(|| perr(format, format!("line {line}"), "missing coordinate"))?;
    let v: f64 = tok.parse().map_err(|_| {
        perr(
            format,
            format!("line {line}"),
            format!("bad number {tok:?}"),
        )
    })?;
    if !v.is_finite() {
        return Err(perr(
            format,
            format!("line {line}"),
            "non-finite coordinate",
        ));
    }
    Ok(v)
}

/// Fan-triangulates a polygon given by vertex indices.
fn push_polygon(
    format: &'static str,
    location: impl Fn() -> String,
    poly: &[u32],
    nv: usize,
    faces: &mut Vec<[u32; 3]>,
) -> Result<(), MeshError> {
    if poly.len() < 3 {
        return Err(perr(
            format,
            location(),
            "polygon with fewer than 3 corners",
        ));
    }
    if let Some(&i) = poly.iter().find(|&&i| i as usize >= nv) {
        return Err(perr(
            format,
            location(),
            format!("vertex index {i} out of range ({nv} vertices)"),
        ));
    }
    for k in 1..poly.len() - 1 {
        faces.push([poly[0], poly[k], poly[k + 1]]);
    }
    Ok(())
}

/// Reads an OFF file (`OFF`, counts `V F E`, V lines `x y z`, F lines `n i_1 … i_n`; `#`
/// comments).
pub fn read_off(bytes: &[u8]) -> Result<Mesh, MeshError> {
    const F: &str = "OFF";
    let mut lines = text_lines(F, bytes, '#')?;
    let (ln, first) = lines
        .next()
        .ok_or_else(|| perr(F, "line 1", "empty file"))?;
    // The header may be "OFF" alone or "OFF V F E" on one line.
    let rest = first
        .strip_prefix("OFF")
        .ok_or_else(|| perr(F, format!("line {ln}"), "file does not start with OFF"))?
        .trim();
    let (ln, counts) = if rest.is_empty() {
        lines
            .next()
            .ok_or_else(|| perr(F, format!("line {}", ln + 1), "missing counts line"))?
    } else {
        (ln, rest)
    };
    let c: Vec<usize> = counts
        .split_whitespace()
        .map(|t| t.parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| perr(F, format!("line {ln}"), format!("bad counts {counts:?}")))?;
    if c.len() < 2 {
        return Err(perr(F, format!("line {ln}"), "expected 'V F E' counts"));
    }
    let (nv, nf) = (c[0], c[1]);
    let cap = bytes.len() / 8;
    let mut vertices = Vec::with_capacity(nv.min(cap));
    let mut faces = Vec::with_capacity(nf.min(cap));
    let header = ln;
    let short = |what: &str, found: usize| {
        perr(
            F,
            "end of file",
            format!(
                "the counts on line {header} announce {nv} vertices and {nf} faces, \
                 but the file ends after {found} {what}"
            ),
        )
    };
    for k in 0..nv {
        let (ln, l) = lines.next().ok_or_else(|| short("vertices", k))?;
        let mut t = l.split_whitespace();
        let x = parse_f64(F, ln, t.next())?;
        let y = parse_f64(F, ln, t.next())?;
        let z = parse_f64(F, ln, t.next())?;
        vertices.push([x, y, z]);
    }
    for k in 0..nf {
        let (ln, l) = lines.next().ok_or_else(|| short("faces", k))?;
        let loc = || format!("line {ln}");
        let toks: Vec<u32> = l
            .split_whitespace()
            .map(|t| t.parse::<u32>())
            .collect::<Result<_, _>>()
            .map_err(|_| perr(F, loc(), format!("bad face {l:?}")))?;
        let n = *toks.first().ok_or_else(|| perr(F, loc(), "empty face"))? as usize;
        if toks.len() < n + 1 {
            return Err(perr(F, loc(), format!("face announces {n} corners")));
        }
        push_polygon(F, loc, &toks[1..=n], nv, &mut faces)?;
    }
    Ok(Mesh { vertices, faces })
}

/// Reads a Wavefront OBJ file: `v x y z` and `f a b c …` lines (1-based or negative relative
/// indices, `a/t/n` forms accepted); everything else ignored.
pub fn read_obj(bytes: &[u8]) -> Result<Mesh, MeshError> {
    const F: &str = "OBJ";
    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    for (ln, l) in text_lines(F, bytes, '#')? {
        let mut t = l.split_whitespace();
        match t.next() {
            Some("v") => {
                let x = parse_f64(F, ln, t.next())?;
                let y = parse_f64(F, ln, t.next())?;
                let z = parse_f64(F, ln, t.next())?;
                vertices.push([x, y, z]);
            }
            Some("f") => {
                let loc = || format!("line {ln}");
                let nv = vertices.len() as i64;
                let mut poly = Vec::with_capacity(4);
                for tok in t {
                    let first = tok.split('/').next().unwrap_or("");
                    let i: i64 = first
                        .parse()
                        .map_err(|_| perr(F, loc(), format!("bad face index {tok:?}")))?;
                    let i = match i {
                        i if i > 0 => i - 1,
                        i if i < 0 => nv + i,
                        _ => return Err(perr(F, loc(), "face index 0 (OBJ indices start at 1)")),
                    };
                    if i < 0 || i >= nv {
                        return Err(perr(F, loc(), format!("face index {tok} out of range")));
                    }
                    poly.push(i as u32);
                }
                push_polygon(F, loc, &poly, vertices.len(), &mut faces)?;
            }
            _ => {}
        }
    }
    Ok(Mesh { vertices, faces })
}

/// Merges STL corners with bit-identical coordinates into shared vertices.
#[derive(Default)]
struct Welder {
    map: HashMap<[u64; 3], u32>,
    vertices: Vec<[f64; 3]>,
}
impl Welder {
    fn index(&mut self, p: [f64; 3]) -> u32 {
        // +0.0 and −0.0 are the same point.
        let key = p.map(|x| if x == 0.0 { 0u64 } else { x.to_bits() });
        let vs = &mut self.vertices;
        *self.map.entry(key).or_insert_with(|| {
            vs.push(p);
            (vs.len() - 1) as u32
        })
    }
}

/// Reads an STL file, ASCII (`solid … facet … vertex x y z … endsolid`) or binary (80-byte
/// header, u32 count, 50 bytes per triangle). A file is taken as binary when its length is
/// exactly 84 + 50·count, whatever its first bytes say.
pub fn read_stl(bytes: &[u8]) -> Result<Mesh, MeshError> {
    const F: &str = "STL";
    if bytes.len() >= 84 {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64;
        if 84 + 50 * n == bytes.len() as u64 {
            let mut w = Welder::default();
            let mut faces = Vec::with_capacity(n as usize);
            for t in 0..n as usize {
                let base = 84 + 50 * t + 12; // skip the normal
                let mut f = [0u32; 3];
                for (k, fk) in f.iter_mut().enumerate() {
                    let mut p = [0.0; 3];
                    for (d, pd) in p.iter_mut().enumerate() {
                        let o = base + 12 * k + 4 * d;
                        let v = f32::from_le_bytes([
                            bytes[o],
                            bytes[o + 1],
                            bytes[o + 2],
                            bytes[o + 3],
                        ]);
                        if !v.is_finite() {
                            return Err(perr(F, format!("byte {o}"), "non-finite coordinate"));
                        }
                        *pd = v as f64;
                    }
                    *fk = w.index(p);
                }
                faces.push(f);
            }
            return Ok(Mesh {
                vertices: w.vertices,
                faces,
            });
        }
    }
    let head = &bytes[..bytes.len().min(5)];
    if !head.eq_ignore_ascii_case(b"solid") {
        return Err(perr(
            F,
            "byte 0",
            "neither ASCII STL (starts with 'solid') nor binary STL (length 84 + 50·count)",
        ));
    }
    let mut w = Welder::default();
    let mut faces = Vec::new();
    let mut corner: Vec<u32> = Vec::with_capacity(3);
    let mut in_loop = false;
    for (ln, l) in text_lines(F, bytes, '\u{0}')? {
        let mut t = l.split_whitespace();
        match t.next() {
            Some("outer") => {
                in_loop = true;
                corner.clear();
            }
            Some("vertex") => {
                if !in_loop {
                    return Err(perr(F, format!("line {ln}"), "vertex outside 'outer loop'"));
                }
                let x = parse_f64(F, ln, t.next())?;
                let y = parse_f64(F, ln, t.next())?;
                let z = parse_f64(F, ln, t.next())?;
                corner.push(w.index([x, y, z]));
            }
            Some("endloop") => {
                if corner.len() != 3 {
                    return Err(perr(
                        F,
                        format!("line {ln}"),
                        format!("facet with {} vertices, expected 3", corner.len()),
                    ));
                }
                faces.push([corner[0], corner[1], corner[2]]);
                in_loop = false;
            }
            _ => {}
        }
    }
    if in_loop {
        return Err(perr(F, "end of file", "unterminated 'outer loop'"));
    }
    Ok(Mesh {
        vertices: w.vertices,
        faces,
    })
}

/// Scalar types of PLY properties.
#[derive(Clone, Copy, Debug)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}
impl PlyType {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => PlyType::I8,
            "uchar" | "uint8" => PlyType::U8,
            "short" | "int16" => PlyType::I16,
            "ushort" | "uint16" => PlyType::U16,
            "int" | "int32" => PlyType::I32,
            "uint" | "uint32" => PlyType::U32,
            "float" | "float32" => PlyType::F32,
            "double" | "float64" => PlyType::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            PlyType::I8 | PlyType::U8 => 1,
            PlyType::I16 | PlyType::U16 => 2,
            PlyType::I32 | PlyType::U32 | PlyType::F32 => 4,
            PlyType::F64 => 8,
        }
    }
    /// Reads a little-endian value (caller checked the length).
    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            PlyType::I8 => b[0] as i8 as f64,
            PlyType::U8 => b[0] as f64,
            PlyType::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            PlyType::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            PlyType::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

#[derive(Debug)]
enum PlyProp {
    Scalar(String, PlyType),
    List(String, PlyType, PlyType),
}

struct PlyElement {
    name: String,
    count: usize,
    props: Vec<PlyProp>,
}

/// Reads a PLY file, `format ascii 1.0` or `format binary_little_endian 1.0`: the `vertex`
/// element's `x y z` properties and the `face` element's `vertex_indices` (or `vertex_index`)
/// list; other elements and properties are skipped.
pub fn read_ply(bytes: &[u8]) -> Result<Mesh, MeshError> {
    const F: &str = "PLY";
    // Header: text up to and including the "end_header" line.
    let marker = b"end_header";
    let end = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .ok_or_else(|| perr(F, "header", "no end_header line"))?;
    let mut body = end + marker.len();
    // the header line ends with \n or \r\n
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) == Some(&b'\n') {
        body += 1;
    }
    let header = std::str::from_utf8(&bytes[..end])
        .map_err(|_| perr(F, "header", "header is not valid text"))?;
    let mut lines = header.lines().enumerate();
    match lines.next() {
        Some((_, l)) if l.trim() == "ply" => {}
        _ => return Err(perr(F, "line 1", "file does not start with 'ply'")),
    }
    let mut binary = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    for (i, l) in lines {
        let loc = || format!("line {}", i + 1);
        let t: Vec<&str> = l.split_whitespace().collect();
        match t.as_slice() {
            ["format", "ascii", _] => binary = Some(false),
            ["format", "binary_little_endian", _] => binary = Some(true),
            ["format", other, ..] => {
                return Err(perr(F, loc(), format!("unsupported format {other:?}")))
            }
            ["element", name, count] => elements.push(PlyElement {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| perr(F, loc(), format!("bad element count {count:?}")))?,
                props: Vec::new(),
            }),
            ["property", "list", ct, it, name] => {
                let (ct, it) = PlyType::parse(ct)
                    .zip(PlyType::parse(it))
                    .ok_or_else(|| perr(F, loc(), "unknown list property type"))?;
                elements
                    .last_mut()
                    .ok_or_else(|| perr(F, loc(), "property before any element"))?
                    .props
                    .push(PlyProp::List(name.to_string(), ct, it));
            }
            ["property", ty, name] => {
                let ty = PlyType::parse(ty)
                    .ok_or_else(|| perr(F, loc(), format!("unknown property type {ty:?}")))?;
                elements
                    .last_mut()
                    .ok_or_else(|| perr(F, loc(), "property before any element"))?
                    .props
                    .push(PlyProp::Scalar(name.to_string(), ty));
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            _ => return Err(perr(F, loc(), format!("unexpected header line {l:?}"))),
        }
    }
    let binary = binary.ok_or_else(|| perr(F, "header", "no format line"))?;
    let data = &bytes[body..];
    // A source of numbers: ASCII tokens or little-endian binary values.
    let mut tokens = if binary {
        None
    } else {
        let text =
            std::str::from_utf8(data).map_err(|_| perr(F, "body", "ASCII body is not text"))?;
        Some(text.split_whitespace())
    };
    let mut pos = 0usize;
    let mut next = |ty: PlyType| -> Result<f64, MeshError> {
        match tokens.as_mut() {
            Some(tok) => {
                let s = tok
                    .next()
                    .ok_or_else(|| perr(F, "body", "unexpected end of data"))?;
                s.parse::<f64>()
                    .map_err(|_| perr(F, "body", format!("bad number {s:?}")))
            }
            None => {
                let n = ty.size();
                let b = data.get(pos..pos + n).ok_or_else(|| {
                    perr(F, format!("byte {}", body + pos), "unexpected end of data")
                })?;
                pos += n;
                Ok(ty.read_le(b))
            }
        }
    };
    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    let mut nv_declared = None;
    let cap = bytes.len() / 4;
    for el in &elements {
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face";
        if is_vertex {
            let has = |n: &str| {
                el.props
                    .iter()
                    .any(|p| matches!(p, PlyProp::Scalar(m, _) if m == n))
            };
            if !(has("x") && has("y") && has("z")) {
                return Err(perr(F, "header", "vertex element lacks x, y or z"));
            }
            nv_declared = Some(el.count);
            vertices.reserve(el.count.min(cap));
        }
        if is_face {
            faces.reserve(el.count.min(cap));
        }
        let mut poly: Vec<u32> = Vec::new();
        for _ in 0..el.count {
            let mut p = [0.0; 3];
            for prop in &el.props {
                match prop {
                    PlyProp::Scalar(name, ty) => {
                        let v = next(*ty)?;
                        if is_vertex {
                            match name.as_str() {
                                "x" => p[0] = v,
                                "y" => p[1] = v,
                                "z" => p[2] = v,
                                _ => {}
                            }
                        }
                    }
                    PlyProp::List(name, ct, it) => {
                        let n = next(*ct)?;
                        if !((0.0..=1e6).contains(&n) && n.fract() == 0.0) {
                            return Err(perr(F, "body", format!("bad list length {n}")));
                        }
                        let want = is_face && (name == "vertex_indices" || name == "vertex_index");
                        poly.clear();
                        for _ in 0..n as usize {
                            let v = next(*it)?;
                            if want {
                                if !((0.0..=u32::MAX as f64).contains(&v) && v.fract() == 0.0) {
                                    return Err(perr(F, "body", format!("bad vertex index {v}")));
                                }
                                poly.push(v as u32);
                            }
                        }
                        if want {
                            let nv = nv_declared.ok_or_else(|| {
                                perr(F, "header", "face element before vertex element")
                            })?;
                            push_polygon(F, || "body".into(), &poly, nv, &mut faces)?;
                        }
                    }
                }
            }
            if is_vertex {
                if !p.iter().all(|x| x.is_finite()) {
                    return Err(perr(F, "body", "non-finite coordinate"));
                }
                vertices.push(p);
            }
        }
    }
    if nv_declared.is_none() {
        return Err(perr(F, "header", "no vertex element"));
    }
    Ok(Mesh { vertices, faces })
}

/// Writes a mesh as OFF with shortest round-trip decimal coordinates, so that
/// `read_off(write_off(m)) == m` exactly.
pub fn write_off(mesh: &Mesh, mut w: impl Write) -> std::io::Result<()> {
    writeln!(w, "OFF")?;
    writeln!(w, "{} {} 0", mesh.vertices.len(), mesh.faces.len())?;
    for v in &mesh.vertices {
        writeln!(w, "{:?} {:?} {:?}", v[0], v[1], v[2])?;
    }
    for f in &mesh.faces {
        writeln!(w, "3 {} {} {}", f[0], f[1], f[2])?;
    }
    Ok(())
}

/// Writes a mesh as Wavefront OBJ (1-based indices), round-trip exact like [`write_off`].
pub fn write_obj(mesh: &Mesh, mut w: impl Write) -> std::io::Result<()> {
    for v in &mesh.vertices {
        writeln!(w, "v {:?} {:?} {:?}", v[0], v[1], v[2])?;
    }
    for f in &mesh.faces {
        writeln!(w, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1)?;
    }
    Ok(())
}

/// Writes a mesh to a file, OFF or OBJ by extension.
pub fn write_mesh(mesh: &Mesh, path: impl AsRef<Path>) -> Result<(), MeshError> {
    let path = path.as_ref();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    let io = |source| MeshError::Io {
        path: path.display().to_string(),
        source,
    };
    let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    match ext.as_str() {
        "off" => write_off(mesh, file).map_err(io),
        "obj" => write_obj(mesh, file).map_err(io),
        _ => Err(MeshError::UnknownFormat(path.display().to_string())),
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn tetra() -> Mesh {
        Mesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        )
        .unwrap()
    }

    #[test]
    fn membrane_off_obj_round_trip_exact() {
        let m = Mesh::icosphere(3, 2.5, [0.1, 0.2, 0.3]).unwrap();
        let mut buf = Vec::new();
        write_off(&m, &mut buf).unwrap();
        assert_eq!(read_off(&buf).unwrap(), m);
        let mut buf = Vec::new();
        write_obj(&m, &mut buf).unwrap();
        assert_eq!(read_obj(&buf).unwrap(), m);
    }

    #[test]
    fn membrane_reads_each_format() {
        let t = tetra();
        let off =
            "OFF\n# c\n4 4 6\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
        assert_eq!(read_off(off.as_bytes()).unwrap(), t);
        let obj = "# tetra\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 1\nf 1 3 2\nf 1/1/1 2/2/2 4/4/4\nf -4 -1 -2\nf 2 3 4\n";
        assert_eq!(read_obj(obj.as_bytes()).unwrap(), t);
        let ply = "ply\nformat ascii 1.0\ncomment x\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n0 0 0 9\n1 0 0 9\n0 1 0 9\n0 0 1 9\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
        assert_eq!(read_ply(ply.as_bytes()).unwrap(), t);
        // binary little-endian PLY with double coordinates and a quad split into a fan
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\nelement face 4\nproperty list uchar uint vertex_indices\nend_header\n".to_vec();
        for v in &t.vertices {
            for x in v {
                b.extend_from_slice(&x.to_le_bytes());
            }
        }
        for f in &t.faces {
            b.push(3);
            for i in f {
                b.extend_from_slice(&i.to_le_bytes());
            }
        }
        assert_eq!(read_ply(&b).unwrap(), t);
        // ASCII STL
        let mut s = String::from("solid t\n");
        for f in &t.faces {
            s += "facet normal 0 0 0\nouter loop\n";
            for &i in f {
                let v = t.vertices[i as usize];
                s += &format!("vertex {} {} {}\n", v[0], v[1], v[2]);
            }
            s += "endloop\nendfacet\n";
        }
        s += "endsolid t\n";
        let m = read_stl(s.as_bytes()).unwrap();
        m.validate().unwrap();
        assert_eq!(m.faces.len(), 4);
        assert_eq!(m.vertices.len(), 4);
        assert!((m.volume() - t.volume()).abs() < 1e-15);
        // binary STL (header starting with "solid" on purpose)
        let mut b = b"solid but binary".to_vec();
        b.resize(80, 0);
        b.extend_from_slice(&4u32.to_le_bytes());
        for f in &t.faces {
            b.extend_from_slice(&[0u8; 12]);
            for &i in f {
                for x in t.vertices[i as usize] {
                    b.extend_from_slice(&(x as f32).to_le_bytes());
                }
            }
            b.extend_from_slice(&[0u8; 2]);
        }
        let m = read_stl(&b).unwrap();
        m.validate().unwrap();
        assert!((m.volume() - t.volume()).abs() < 1e-15);
    }

    #[test]
    fn membrane_readers_reject_garbage_without_panicking() {
        let samples: Vec<Vec<u8>> = vec![
            b"".to_vec(),
            b"OFF".to_vec(),
            b"OFF\n4 4\n0 0 0\n".to_vec(),
            b"OFF\n99999999999 1\n".to_vec(),
            b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n".to_vec(),
            b"OFF\n3 1 0\n0 0 nan\n1 0 0\n0 1 0\n3 0 1 2\n".to_vec(),
            b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n9 0 1 2\n".to_vec(),
            b"v 1 2\nf 1 2 3\n".to_vec(),
            b"v 0 0 0\nf 1 2 3\n".to_vec(),
            b"f 0 1 2\n".to_vec(),
            b"solid x\nvertex 1 2 3\n".to_vec(),
            b"solid x\nouter loop\nvertex 1 2 3\nendloop\n".to_vec(),
            vec![0xff; 200],
            b"ply\nformat binary_big_endian 1.0\nend_header\n".to_vec(),
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1 2\n".to_vec(),
            b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nproperty float y\nproperty float z\nend_header\n\x00\x00".to_vec(),
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n300 1 2 3\n".to_vec(),
            b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n3 0 1 2\n".to_vec(),
        ];
        for (i, s) in samples.iter().enumerate() {
            for r in [read_off, read_obj, read_stl, read_ply] {
                let out = std::panic::catch_unwind(|| r(s));
                assert!(out.is_ok(), "reader panicked on sample {i}");
            }
        }
        for (i, s) in samples.iter().enumerate() {
            let errs = [read_off(s), read_obj(s), read_stl(s), read_ply(s)];
            // Every sample is malformed for the format it pretends to be; OBJ ignores unknown
            // lines, so only require that no reader returns a *valid* mesh.
            for m in errs.into_iter().flatten() {
                assert!(m.validate().is_err(), "sample {i} gave a valid mesh");
            }
        }
        assert!(matches!(
            read_off(b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"),
            Err(MeshError::Parse { .. })
        ));
        assert!(matches!(
            read_mesh("/nonexistent/x.off"),
            Err(MeshError::Io { .. })
        ));
        assert!(matches!(
            read_mesh("x.vtk"),
            Err(MeshError::UnknownFormat(_))
        ));
    }
}
