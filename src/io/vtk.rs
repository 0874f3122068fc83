//! VTK XML writers (ImageData `.vti`, PolyData `.vtp`, their parallel masters `.pvti`/`.pvtp`,
//! and `.pvd` collections), written by hand:
//! the format is a few lines of XML plus appended raw little-endian binary blocks, each
//! preceded by its byte count (header_type UInt64). ParaView and VTK read these directly.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// One data array of an appended-binary VTK file.
pub enum Array<'a> {
    F64 {
        name: &'a str,
        components: usize,
        data: &'a [f64],
    },
    F32 {
        name: &'a str,
        components: usize,
        data: &'a [f32],
    },
    I64 {
        name: &'a str,
        components: usize,
        data: &'a [i64],
    },
}

impl Array<'_> {
    /// VTK type, name and number of components.
    fn meta(&self) -> (&'static str, &str, usize) {
        match self {
            Array::F64 {
                name, components, ..
            } => ("Float64", name, *components),
            Array::F32 {
                name, components, ..
            } => ("Float32", name, *components),
            Array::I64 {
                name, components, ..
            } => ("Int64", name, *components),
        }
    }
    fn header(&self, offset: usize) -> String {
        let (ty, name, nc) = self.meta();
        format!(
            r#"<DataArray type="{ty}" Name="{name}" NumberOfComponents="{nc}" format="appended" offset="{offset}"/>"#
        )
    }
    fn bytes(&self) -> Vec<u8> {
        match self {
            Array::F64 { data, .. } => data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Array::F32 { data, .. } => data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Array::I64 { data, .. } => data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }
}

/// Writes the XML with `{ARRAYS:k}` placeholders replaced by array headers, then the appended
/// data of all arrays in order.
fn write_appended(
    path: &Path,
    xml_head: &str,
    groups: &[&[Array]],
    xml_tail: &str,
) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut out = BufWriter::new(File::create(&tmp)?);
        let mut offset = 0usize;
        let mut blobs = Vec::new();
        let mut head = xml_head.to_string();
        for (k, g) in groups.iter().enumerate() {
            let mut hdrs = String::new();
            for a in g.iter() {
                hdrs.push_str(&a.header(offset));
                hdrs.push('\n');
                let b = a.bytes();
                offset += 8 + b.len();
                blobs.push(b);
            }
            head = head.replace(&format!("{{ARRAYS:{k}}}"), &hdrs);
        }
        out.write_all(head.as_bytes())?;
        out.write_all(xml_tail.as_bytes())?;
        out.write_all(b"<AppendedData encoding=\"raw\">\n_")?;
        for b in &blobs {
            out.write_all(&(b.len() as u64).to_le_bytes())?;
            out.write_all(b)?;
        }
        out.write_all(b"\n</AppendedData>\n</VTKFile>\n")?;
        out.flush()?;
    }
    std::fs::rename(tmp, path)
}

/// Image data on the lattice nodes (Origin 0, Spacing 1), point data arrays in x-fastest order.
pub fn write_vti(path: &Path, size: [usize; 3], point_data: &[Array]) -> std::io::Result<()> {
    let [nx, ny, nz] = size;
    write_vti_piece(path, size, [0, nx - 1, 0, ny - 1, 0, nz - 1], point_data)
}

/// Triangle surface: points, triangles, point and cell data.
pub fn write_vtp(
    path: &Path,
    points: &[[f64; 3]],
    triangles: &[[u32; 3]],
    point_data: &[Array],
    cell_data: &[Array],
) -> std::io::Result<()> {
    let flat: Vec<f64> = points.iter().flatten().copied().collect();
    let conn: Vec<i64> = triangles.iter().flatten().map(|&v| v as i64).collect();
    let offs: Vec<i64> = (1..=triangles.len() as i64).map(|k| 3 * k).collect();
    let head = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n\
         <PolyData>\n<Piece NumberOfPoints=\"{}\" NumberOfVerts=\"0\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"{}\">\n\
         <PointData>\n{{ARRAYS:0}}</PointData>\n<CellData>\n{{ARRAYS:1}}</CellData>\n\
         <Points>\n{{ARRAYS:2}}</Points>\n<Polys>\n{{ARRAYS:3}}</Polys>\n</Piece>\n",
        points.len(),
        triangles.len()
    );
    let pts = [Array::F64 {
        name: "Points",
        components: 3,
        data: &flat,
    }];
    let polys = [
        Array::I64 {
            name: "connectivity",
            components: 1,
            data: &conn,
        },
        Array::I64 {
            name: "offsets",
            components: 1,
            data: &offs,
        },
    ];
    write_appended(
        path,
        &head,
        &[point_data, cell_data, &pts, &polys],
        "</PolyData>\n",
    )
}

/// One piece of a distributed image: the points of `extent` = [x0, x1, y0, y1, z0, z1]
/// (inclusive) of a whole lattice of `whole` points, point data x-fastest over the piece.
pub fn write_vti_piece(
    path: &Path,
    whole: [usize; 3],
    extent: [usize; 6],
    point_data: &[Array],
) -> std::io::Result<()> {
    let [nx, ny, nz] = whole;
    let w = format!("0 {} 0 {} 0 {}", nx - 1, ny - 1, nz - 1);
    let e = extent.map(|v| v.to_string()).join(" ");
    let head = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"ImageData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n\
         <ImageData WholeExtent=\"{w}\" Origin=\"0 0 0\" Spacing=\"1 1 1\">\n<Piece Extent=\"{e}\">\n\
         <PointData>\n{{ARRAYS:0}}</PointData>\n</Piece>\n"
    );
    write_appended(path, &head, &[point_data], "</ImageData>\n")
}

/// The `.pvti` master of a distributed image: the pieces (extent, file relative to the master)
/// and the names, types and components of their point-data arrays (`arrays`' data unused).
pub fn write_pvti(
    path: &Path,
    whole: [usize; 3],
    pieces: &[([usize; 6], String)],
    arrays: &[Array],
) -> std::io::Result<()> {
    let [nx, ny, nz] = whole;
    let mut s = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PImageData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n\
         <PImageData WholeExtent=\"0 {} 0 {} 0 {}\" GhostLevel=\"0\" Origin=\"0 0 0\" Spacing=\"1 1 1\">\n<PPointData>\n",
        nx - 1,
        ny - 1,
        nz - 1
    );
    for a in arrays {
        let (ty, name, nc) = a.meta();
        s.push_str(&format!(
            "<PDataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{nc}\"/>\n"
        ));
    }
    s.push_str("</PPointData>\n");
    for (e, file) in pieces {
        let e = e.map(|v| v.to_string()).join(" ");
        s.push_str(&format!("<Piece Extent=\"{e}\" Source=\"{file}\"/>\n"));
    }
    s.push_str("</PImageData>\n</VTKFile>\n");
    let tmp = path.with_extension("pvti.tmp");
    std::fs::write(&tmp, s)?;
    std::fs::rename(tmp, path)
}

/// The `.pvtp` master of a distributed surface: its pieces (files relative to the master), and
/// the names, types and components of their point- and cell-data arrays (data unused).
pub fn write_pvtp(
    path: &Path,
    pieces: &[String],
    point_data: &[Array],
    cell_data: &[Array],
) -> std::io::Result<()> {
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PPolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n\
         <PPolyData GhostLevel=\"0\">\n",
    );
    for (tag, arrays) in [("PPointData", point_data), ("PCellData", cell_data)] {
        s.push_str(&format!("<{tag}>\n"));
        for a in arrays {
            let (ty, name, nc) = a.meta();
            s.push_str(&format!(
                "<PDataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{nc}\"/>\n"
            ));
        }
        s.push_str(&format!("</{tag}>\n"));
    }
    s.push_str(
        "<PPoints>\n<PDataArray type=\"Float64\" Name=\"Points\" NumberOfComponents=\"3\"/>\n</PPoints>\n",
    );
    for file in pieces {
        s.push_str(&format!("<Piece Source=\"{file}\"/>\n"));
    }
    s.push_str("</PPolyData>\n</VTKFile>\n");
    let tmp = path.with_extension("pvtp.tmp");
    std::fs::write(&tmp, s)?;
    std::fs::rename(tmp, path)
}

/// A `.pvd` collection: (time, file relative to the .pvd) entries, rewritten whole each time.
pub struct Series {
    path: PathBuf,
    entries: Vec<(f64, String)>,
    /// Written to disk (false on the ranks other than 0 of a distributed run).
    write: bool,
}

impl Series {
    /// [`Self::new`] on rank 0 (or in a serial run); a series that writes nothing elsewhere.
    pub fn new_on_root(path: PathBuf) -> Self {
        let mut s = Self::new(path);
        s.write = crate::parallel::is_root();
        s
    }
    /// [`Self::resume`] on rank 0 (or in a serial run); a series that writes nothing elsewhere.
    pub fn resume_on_root(path: PathBuf, last_step: u64) -> std::io::Result<Self> {
        if crate::parallel::is_root() {
            Self::resume(path, last_step)
        } else {
            let mut s = Self::new(path);
            s.write = false;
            Ok(s)
        }
    }
    pub fn new(path: PathBuf) -> Self {
        Self {
            path,
            entries: Vec::new(),
            write: true,
        }
    }
    /// Reopens the series of a resumed run: keeps the entries of `path` whose file name ends in
    /// `_<step>.<ext>` with step ≤ `last_step` (snapshots after the checkpoint are redone) and
    /// rewrites the file. A missing or unreadable series starts empty.
    pub fn resume(path: PathBuf, last_step: u64) -> std::io::Result<Self> {
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let mut entries = Vec::new();
        for line in text.lines() {
            let attr = |name: &str| {
                let key = format!("{name}=\"");
                let start = line.find(&key)? + key.len();
                let len = line[start..].find('"')?;
                Some(line[start..start + len].to_string())
            };
            let (Some(t), Some(f)) = (attr("timestep"), attr("file")) else {
                continue;
            };
            let step = f
                .rsplit_once('_')
                .and_then(|(_, tail)| tail.split('.').next())
                .and_then(|s| s.parse::<u64>().ok());
            if let (Ok(t), Some(step)) = (t.parse::<f64>(), step) {
                if step <= last_step {
                    entries.push((t, f));
                }
            }
        }
        let s = Self {
            path,
            entries,
            write: true,
        };
        s.rewrite()?;
        Ok(s)
    }

    pub fn push(&mut self, time: f64, file: &str) -> std::io::Result<()> {
        self.entries.push((time, file.to_string()));
        self.rewrite()
    }

    fn rewrite(&self) -> std::io::Result<()> {
        if !self.write || self.entries.is_empty() && !self.path.exists() {
            return Ok(());
        }
        let mut s = String::from(
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"1.0\" byte_order=\"LittleEndian\">\n<Collection>\n",
        );
        for (t, f) in &self.entries {
            s.push_str(&format!(
                "<DataSet timestep=\"{t}\" group=\"\" part=\"0\" file=\"{f}\"/>\n"
            ));
        }
        s.push_str("</Collection>\n</VTKFile>\n");
        let tmp = self.path.with_extension("pvd.tmp");
        std::fs::write(&tmp, s)?;
        std::fs::rename(tmp, &self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vti_layout_is_consistent() {
        let dir = std::env::temp_dir().join(format!("capsflow-vtk-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.vti");
        let rho = vec![1.0f64; 2 * 3 * 4];
        write_vti(
            &p,
            [2, 3, 4],
            &[Array::F64 {
                name: "density",
                components: 1,
                data: &rho,
            }],
        )
        .unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        assert!(text.contains("WholeExtent=\"0 1 0 2 0 3\""));
        // Appended block: '_' then u64 length 24·8 then the data.
        let marker = b"encoding=\"raw\">\n_";
        let start = bytes
            .windows(marker.len())
            .position(|w| w == marker)
            .unwrap()
            + marker.len();
        let len = u64::from_le_bytes(bytes[start..start + 8].try_into().unwrap());
        assert_eq!(len, 24 * 8);
        let v = f64::from_le_bytes(bytes[start + 8..start + 16].try_into().unwrap());
        assert_eq!(v, 1.0);
        std::fs::remove_dir_all(&dir).ok();
    }
}
