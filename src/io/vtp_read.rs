//! Reads back the triangle surfaces that [`super::vtk::write_vtp`] writes: a PolyData piece
//! with `Points` (Float64, 3 components) and `Polys` (`connectivity`, `offsets`, Int64) in
//! appended raw little-endian binary with UInt64 block headers, plus the Int64 point array
//! `capsule` and the Float64 cell arrays (face fields: energy density, area ratio, invariants,
//! tensions) when present. Only that layout is accepted; anything else (other encodings,
//! compressed or truncated files, out-of-range indices, non-triangles) is an error that says
//! what is wrong, never a panic.

use std::path::Path;

/// A triangulated surface (all membranes of a snapshot).
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    pub points: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Capsule index of each point (the `capsule` point array), if the file has one.
    pub capsule: Option<Vec<i64>>,
    /// Scalar face fields by name, one value per triangle: the file's one-component Float64
    /// cell arrays as they are, and of each nine-component one (a membrane tension tensor)
    /// the mean tension, half its trace (the tensor is tangential, so the trace is the sum of
    /// the two principal tensions).
    pub cell_fields: Vec<(String, Vec<f64>)>,
}

impl Surface {
    /// The face field `name`, if the file has it.
    pub fn cell_field(&self, name: &str) -> Option<&[f64]> {
        self.cell_fields
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_slice())
    }
}

/// Why a `.vtp` could not be read.
#[derive(Debug, thiserror::Error)]
pub enum VtpError {
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: String, message: String },
}

/// One `<DataArray …/>` header.
struct ArrayHeader {
    name: String,
    ty: String,
    components: usize,
    offset: usize,
    format: String,
}

/// The value of `name="…"` in an XML tag.
fn attr(tag: &str, name: &str) -> Option<String> {
    let key = format!(" {name}=\"");
    let start = tag.find(&key)? + key.len();
    let len = tag[start..].find('"')?;
    Some(tag[start..start + len].to_string())
}

/// Reads a membrane snapshot written by `write_vtp`.
pub fn read_vtp(path: &Path) -> Result<Surface, VtpError> {
    let bytes = std::fs::read(path).map_err(|source| VtpError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse_vtp(&bytes).map_err(|message| VtpError::Format {
        path: path.display().to_string(),
        message,
    })
}

/// Reads a membrane snapshot: a `.vtp`, or the `.pvtp` master of a distributed run, whose
/// pieces (one per rank) are read and joined in the order listed.
pub fn read_surface(path: &Path) -> Result<Surface, VtpError> {
    if path.extension().is_none_or(|e| e != "pvtp") {
        return read_vtp(path);
    }
    let text = std::fs::read_to_string(path).map_err(|source| VtpError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let format = |message: String| VtpError::Format {
        path: path.display().to_string(),
        message,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut out = Surface {
        points: Vec::new(),
        triangles: Vec::new(),
        capsule: Some(Vec::new()),
        cell_fields: Vec::new(),
    };
    let mut pieces = 0;
    for tag in text.split('<').filter(|t| t.starts_with("Piece ")) {
        let src = attr(tag, "Source").ok_or_else(|| format("a <Piece> without Source".into()))?;
        let piece = read_vtp(&dir.join(&src))?;
        let base =
            u32::try_from(out.points.len()).map_err(|_| format("more than 2^32 points".into()))?;
        out.triangles.extend(
            piece
                .triangles
                .iter()
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
        match (&mut out.capsule, piece.capsule) {
            (Some(all), Some(ids)) => all.extend(ids),
            (c, _) => *c = None,
        }
        // Fields every piece has, joined in piece order.
        if pieces == 0 {
            out.cell_fields = piece.cell_fields;
        } else {
            out.cell_fields.retain_mut(|(name, all)| {
                match piece.cell_fields.iter().find(|(n, _)| n == name) {
                    Some((_, v)) => {
                        all.extend(v);
                        true
                    }
                    None => false,
                }
            });
        }
        out.points.extend(piece.points);
        pieces += 1;
    }
    if pieces == 0 {
        return Err(format("no <Piece Source=…> entries".into()));
    }
    Ok(out)
}

/// Parses the bytes of a `.vtp` (see the module doc).
pub fn parse_vtp(bytes: &[u8]) -> Result<Surface, String> {
    let end = bytes.trim_ascii_end();
    if !end.ends_with(b"</VTKFile>") {
        return Err("truncated: the file does not end with </VTKFile>".into());
    }
    let marker = b"<AppendedData encoding=\"raw\">";
    let at = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .ok_or("no <AppendedData encoding=\"raw\"> block (not a capsflow membrane file?)")?;
    let head = std::str::from_utf8(&bytes[..at]).map_err(|_| "the XML header is not UTF-8")?;
    let underscore = bytes[at + marker.len()..]
        .iter()
        .position(|&b| b == b'_')
        .ok_or("the appended data has no leading `_`")?;
    let data = &bytes[at + marker.len() + underscore + 1..];
    if !head.contains("type=\"PolyData\"") {
        return Err("not a PolyData file".into());
    }
    if !head.contains("byte_order=\"LittleEndian\"") || !head.contains("header_type=\"UInt64\"") {
        return Err("expected byte_order=\"LittleEndian\" and header_type=\"UInt64\"".into());
    }
    if head.contains("compressor=") {
        return Err("compressed files are not supported".into());
    }
    let piece = head
        .split("<Piece")
        .nth(1)
        .and_then(|p| p.split('>').next())
        .ok_or("no <Piece>")?;
    let count = |name: &str| -> Result<usize, String> {
        attr(piece, name)
            .ok_or(format!("<Piece> has no {name}"))?
            .parse()
            .map_err(|_| format!("<Piece> {name} is not a count"))
    };
    let (n_points, n_polys) = (count("NumberOfPoints")?, count("NumberOfPolys")?);
    // Array headers with the section they are in.
    let mut arrays: Vec<(String, ArrayHeader)> = Vec::new();
    let mut section = String::new();
    for tag in head.split('<').skip(1) {
        let tag = tag.split('>').next().unwrap_or("");
        let tag_name = tag.split_whitespace().next().unwrap_or("");
        match tag_name {
            "PointData" | "CellData" | "Points" | "Polys" | "Verts" | "Lines" | "Strips" => {
                section = tag_name.to_string()
            }
            "DataArray" => {
                let get = |n: &str| attr(&format!(" {tag}"), n).unwrap_or_default();
                let header = ArrayHeader {
                    name: get("Name"),
                    ty: get("type"),
                    components: get("NumberOfComponents").parse().unwrap_or(1),
                    offset: get("offset")
                        .parse()
                        .map_err(|_| format!("DataArray {:?} has no offset", get("Name")))?,
                    format: get("format"),
                };
                arrays.push((section.clone(), header));
            }
            _ => {}
        }
    }
    let find = |section: &str, name: Option<&str>| {
        arrays
            .iter()
            .find(|(s, a)| s == section && name.is_none_or(|n| a.name == n))
            .map(|(_, a)| a)
    };
    let block = |a: &ArrayHeader, ty: &str, components: usize, n: usize| -> Result<&[u8], String> {
        if a.format != "appended" || a.ty != ty || a.components != components {
            return Err(format!(
                "array {:?}: expected {ty} with {components} components in appended format, got {} with {} ({})",
                a.name, a.ty, a.components, a.format
            ));
        }
        let len_at = a.offset;
        let past = || {
            format!(
                "array {:?}: offset {} is past the end of the file",
                a.name, a.offset
            )
        };
        let len_bytes = data
            .get(len_at..len_at.checked_add(8).ok_or_else(past)?)
            .ok_or_else(past)?;
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
        let expected = n.checked_mul(components * 8).ok_or("counts overflow")?;
        if len != expected {
            return Err(format!(
                "array {:?}: block of {len} bytes, expected {expected} ({n} × {components} × 8)",
                a.name
            ));
        }
        let end = (len_at + 8).checked_add(len).ok_or_else(past)?;
        data.get(len_at + 8..end).ok_or(format!(
            "array {:?}: truncated ({len} bytes announced)",
            a.name
        ))
    };
    let f64s = |b: &[u8]| -> Vec<f64> {
        b.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    };
    let i64s = |b: &[u8]| -> Vec<i64> {
        b.chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    };
    let pts = find("Points", None).ok_or("no <Points> array")?;
    let flat = f64s(block(pts, "Float64", 3, n_points)?);
    if flat.iter().any(|v| !v.is_finite()) {
        return Err("a point coordinate is not finite".into());
    }
    let points: Vec<[f64; 3]> = flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let conn = find("Polys", Some("connectivity")).ok_or("no Polys connectivity array")?;
    let offs = find("Polys", Some("offsets")).ok_or("no Polys offsets array")?;
    let offsets = i64s(block(offs, "Int64", 1, n_polys)?);
    if offsets
        .iter()
        .enumerate()
        .any(|(k, &o)| o != 3 * (k as i64 + 1))
    {
        return Err("only triangles are supported (offsets must be 3, 6, 9, …)".into());
    }
    let connectivity = i64s(block(conn, "Int64", 1, 3 * n_polys)?);
    if let Some(bad) = connectivity
        .iter()
        .find(|&&v| v < 0 || v as usize >= n_points)
    {
        return Err(format!(
            "triangle corner {bad} is not one of the {n_points} points"
        ));
    }
    let triangles = connectivity
        .chunks_exact(3)
        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32])
        .collect();
    let capsule = match find("PointData", Some("capsule")) {
        Some(a) => Some(i64s(block(a, "Int64", 1, n_points)?)),
        None => None,
    };
    let mut cell_fields = Vec::new();
    for (_, a) in arrays
        .iter()
        .filter(|(s, a)| s == "CellData" && a.ty == "Float64")
    {
        let values = match a.components {
            1 => f64s(block(a, "Float64", 1, n_polys)?),
            9 => f64s(block(a, "Float64", 9, n_polys)?)
                .chunks_exact(9)
                .map(|t| 0.5 * (t[0] + t[4] + t[8]))
                .collect(),
            _ => continue,
        };
        cell_fields.push((a.name.clone(), values));
    }
    Ok(Surface {
        points,
        triangles,
        capsule,
        cell_fields,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::vtk::{write_vtp, Array};

    #[test]
    fn reads_back_what_write_vtp_writes_and_rejects_damage() {
        let dir = std::env::temp_dir().join(format!("capsflow-vtpread-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("m.vtp");
        let points = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.5, 0.0],
            [0.0, 0.0, 2.0],
        ];
        let tris = vec![[0, 1, 2], [0, 1, 3], [1, 2, 3]];
        let cap = vec![0i64, 0, 1, 1];
        let force = vec![0.5; 12];
        let w = vec![1.0, 2.0, 3.0];
        // Tension tensors diag(1, 2, 0), diag(3, 3, 0) and an off-diagonal one.
        let mut tension = vec![0.0; 27];
        (tension[0], tension[4]) = (1.0, 2.0);
        (tension[9], tension[13]) = (3.0, 3.0);
        (tension[19], tension[21], tension[26]) = (5.0, 5.0, 4.0);
        write_vtp(
            &p,
            &points,
            &tris,
            &[
                Array::F64 {
                    name: "force",
                    components: 3,
                    data: &force,
                },
                Array::I64 {
                    name: "capsule",
                    components: 1,
                    data: &cap,
                },
            ],
            &[
                Array::F64 {
                    name: "energy_density",
                    components: 1,
                    data: &w,
                },
                Array::F64 {
                    name: "elastic_tension",
                    components: 9,
                    data: &tension,
                },
            ],
        )
        .unwrap();
        let s = read_vtp(&p).unwrap();
        assert_eq!(s.points, points);
        assert_eq!(s.triangles, tris);
        assert_eq!(s.capsule, Some(cap));
        // Face fields: as written, and a tensor's mean tension (half its trace).
        assert_eq!(s.cell_field("energy_density"), Some(&w[..]));
        assert_eq!(s.cell_field("elastic_tension"), Some(&[1.5, 3.0, 2.0][..]));
        assert_eq!(s.cell_field("force"), None);

        let bytes = std::fs::read(&p).unwrap();
        // Truncations anywhere (but the final newline): errors, no panics.
        for cut in (0..bytes.len() - 1).step_by(7) {
            assert!(parse_vtp(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        // A corner out of range.
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let bad = text.replace("NumberOfPoints=\"4\"", "NumberOfPoints=\"2\"");
        assert!(parse_vtp(bad.as_bytes()).is_err());
        let e = parse_vtp(b"<VTKFile type=\"ImageData\"></VTKFile>").unwrap_err();
        assert!(e.contains("AppendedData"), "{e}");
        assert!(matches!(
            read_vtp(&dir.join("missing.vtp")),
            Err(VtpError::Io { .. })
        ));
        std::fs::remove_dir_all(&dir).ok();
    }
}
