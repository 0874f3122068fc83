//! What the distributed-run tests share (`tests/parallel.rs` on thread ranks, `tests/mpi.rs`
//! through `mpirun`): a flow that varies along every axis, and file-tree comparisons.

use capsflow::fluid::{Fluid, Storage, ZBoundary};
use capsflow::io::checkpoint::Checkpoint;
use capsflow::lattice;
use capsflow::sim::driver;
use std::collections::BTreeMap;
use std::path::Path;

/// The lattice of these tests: ny = 12 splits between up to 6 ranks.
pub const SIZE: [usize; 3] = [20, 12, 10];

/// A flow that varies along every axis (a shear wave in y plus a vortex and a little density
/// noise), as exported populations of a serial lattice.
pub fn perturbed<S: Storage>() -> Vec<u8> {
    let mut fl = Fluid::<S>::new(SIZE, 0.8, ZBoundary::Periodic);
    let [nx, ny, nz] = SIZE;
    let tau = std::f64::consts::TAU;
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let (fx, fy, fz) = (x as f64 / nx as f64, y as f64 / ny as f64, z as f64);
                let u = [
                    0.02 * (tau * fy).sin() + 0.003 * (0.7 * fz).cos(),
                    0.01 * (tau * fx).sin() * (0.3 * fz).cos(),
                    0.005 * (tau * (fx + 2.0 * fy)).cos(),
                ];
                let drho = 1e-3 * ((x * 7 + y * 13 + z * 5) % 11) as f64 / 11.0;
                let idx = fl.index(x, y, z);
                fl.set_populations(idx, &lattice::equilibrium_shifted(drho, u));
            }
        }
    }
    fl.export_populations()
}

/// The walls of these tests, moving in x and y.
pub fn walls() -> ZBoundary {
    ZBoundary::Walls {
        bottom: [-0.01, 0.0, 0.0],
        top: [0.01, 0.002, 0.0],
    }
}

/// Every file under `dir` (relative path → bytes).
pub fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                let bytes = without_provenance(&rel, std::fs::read(&p).unwrap());
                out.insert(rel, bytes);
            }
        }
    }
    out
}

/// A file's bytes without the record of the process that wrote it: the `[provenance]` table of
/// `config.resolved.toml` and the `provenance` and `wall_clock_s` fields of `summary.json` name
/// the date, the command line, the threads and the ranks, which a distributed run or a resumed
/// one changes by design; every other byte must still agree.
pub fn without_provenance(rel: &str, bytes: Vec<u8>) -> Vec<u8> {
    let name = Path::new(rel).file_name().and_then(|n| n.to_str());
    match name {
        Some("config.resolved.toml") => {
            let text = String::from_utf8(bytes).unwrap();
            let kept: Vec<&str> = match text.find("\n[provenance]") {
                Some(at) => {
                    let rest = &text[at + 1..];
                    // the table ends at the next table header, if any
                    let end = rest[1..].find("\n[").map(|e| e + 2).unwrap_or(rest.len());
                    vec![&text[..at + 1], &rest[end..]]
                }
                None => vec![&text[..]],
            };
            kept.concat().into_bytes()
        }
        Some("summary.json") => {
            let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            if let Some(o) = v.as_object_mut() {
                o.remove("provenance");
                o.remove("wall_clock_s");
            }
            serde_json::to_vec_pretty(&v).unwrap()
        }
        _ => bytes,
    }
}

/// Asserts two file trees are the same, file by file, byte for byte.
pub fn assert_same(a: &BTreeMap<String, Vec<u8>>, b: &BTreeMap<String, Vec<u8>>, what: &str) {
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "{what}: different files"
    );
    for (k, v) in a {
        assert!(v == &b[k], "{what}: {k} differs");
    }
}

/// Copies a folder tree.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let t = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &t);
        } else {
            std::fs::copy(&p, &t).unwrap();
        }
    }
}

/// The XML head of a VTK file's bytes and where its appended raw data starts.
fn split_appended(bytes: &[u8]) -> (String, usize) {
    let marker = b"encoding=\"raw\">\n_";
    let at = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .unwrap();
    (
        String::from_utf8_lossy(&bytes[..at]).to_string(),
        at + marker.len(),
    )
}

/// The piece extent and the appended data blocks of a `.vti` file's bytes.
pub fn vti_blocks_of(bytes: &[u8]) -> ([usize; 6], Vec<Vec<u8>>) {
    let (head, data) = split_appended(bytes);
    let key = "<Piece Extent=\"";
    let s = head.find(key).unwrap() + key.len();
    let e = head[s..].find('"').unwrap();
    let ext: Vec<usize> = head[s..s + e]
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    let mut blocks = Vec::new();
    let mut p = data;
    while p + 8 <= bytes.len() && bytes[p] != b'\n' {
        let n = u64::from_le_bytes(bytes[p..p + 8].try_into().unwrap()) as usize;
        blocks.push(bytes[p + 8..p + 8 + n].to_vec());
        p += 8 + n;
    }
    (ext.try_into().unwrap(), blocks)
}

/// The data blocks of a distributed snapshot (`.pvti` and its pieces) assembled in the layout
/// of the whole lattice, as a serial `.vti` holds them. Pieces are blocks of rows and planes,
/// whole in x; the rows they share must hold the same data in each.
pub fn assemble_pvti(path: &Path, whole: [usize; 3]) -> Vec<Vec<u8>> {
    let text = std::fs::read_to_string(path).unwrap();
    let [nx, ny, nz] = whole;
    let mut out: Vec<Vec<u8>> = Vec::new();
    let mut written = vec![false; ny * nz];
    for line in text.lines().filter(|l| l.starts_with("<Piece ")) {
        let src = line.split("Source=\"").nth(1).unwrap();
        let src = src.split('"').next().unwrap();
        let (ext, blocks) = vti_blocks_of(&std::fs::read(path.with_file_name(src)).unwrap());
        assert_eq!((ext[0], ext[1]), (0, nx - 1));
        let (h, d) = (ext[3] - ext[2] + 1, ext[5] - ext[4] + 1);
        if out.is_empty() {
            out = blocks
                .iter()
                .map(|b| vec![0u8; b.len() / (nx * h * d) * nx * ny * nz])
                .collect();
        }
        for (o, b) in out.iter_mut().zip(&blocks) {
            let bpp = b.len() / (nx * h * d);
            for (kz, z) in (ext[4]..=ext[5]).enumerate() {
                for (k, y) in (ext[2]..=ext[3]).enumerate() {
                    let src = &b[bpp * nx * (k + h * kz)..][..bpp * nx];
                    let dst = &mut o[bpp * nx * (y + ny * z)..][..bpp * nx];
                    if written[y + ny * z] {
                        assert!(
                            dst == src,
                            "{}: row {y} of plane {z} differs between pieces",
                            path.display()
                        );
                    }
                    dst.copy_from_slice(src);
                }
            }
        }
        for z in ext[4]..=ext[5] {
            written[ext[2] + ny * z..=ext[3] + ny * z].fill(true);
        }
    }
    assert!(
        written.iter().all(|&w| w),
        "{}: rows missing",
        path.display()
    );
    out
}

/// One data array of a `.vtp`: its name, whether it is per point (else per cell), its bytes.
pub type VtpArray = (String, bool, Vec<u8>);

/// The data arrays of a `.vtp` file's bytes, in file order, with the piece's numbers of points
/// and polygons.
pub fn vtp_blocks_of(bytes: &[u8]) -> (usize, usize, Vec<VtpArray>) {
    let (head, data) = split_appended(bytes);
    let attr = |tag: &str, name: &str| -> String {
        let key = format!(" {name}=\"");
        let s = tag.find(&key).unwrap() + key.len();
        tag[s..s + tag[s..].find('"').unwrap()].to_string()
    };
    let (mut points, mut polys, mut per_point) = (0, 0, true);
    let mut arrays = Vec::new();
    for tag in head.split('<') {
        if tag.starts_with("Piece ") {
            points = attr(tag, "NumberOfPoints").parse().unwrap();
            polys = attr(tag, "NumberOfPolys").parse().unwrap();
        } else if tag.starts_with("PointData") || tag.starts_with("Points") {
            per_point = true;
        } else if tag.starts_with("CellData") || tag.starts_with("Polys") {
            per_point = false;
        } else if tag.starts_with("DataArray ") {
            let off: usize = attr(tag, "offset").parse().unwrap();
            let p = data + off;
            let n = u64::from_le_bytes(bytes[p..p + 8].try_into().unwrap()) as usize;
            arrays.push((
                attr(tag, "Name"),
                per_point,
                bytes[p + 8..p + 8 + n].to_vec(),
            ));
        }
    }
    (points, polys, arrays)
}

/// The arrays of a distributed membrane snapshot (`.pvtp` and its per-rank pieces, each with
/// the capsules of its rank in ascending order) in the layout of a serial `.vtp`: capsule by
/// capsule (one template: the same node and face counts), connectivity and offsets renumbered.
pub fn assemble_pvtp(path: &Path) -> Vec<VtpArray> {
    let text = std::fs::read_to_string(path).unwrap();
    let i64s = |b: &[u8]| -> Vec<i64> {
        b.chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    };
    // Capsule id → its arrays.
    let mut by_capsule: BTreeMap<i64, Vec<Vec<u8>>> = BTreeMap::new();
    let mut names = Vec::new();
    for tag in text.split('<').filter(|t| t.starts_with("Piece ")) {
        let src = tag
            .split("Source=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        let (points, polys, arrays) =
            vtp_blocks_of(&std::fs::read(path.with_file_name(src)).unwrap());
        names = arrays.iter().map(|(n, p, _)| (n.clone(), *p)).collect();
        let ids = i64s(&arrays.iter().find(|a| a.0 == "capsule").unwrap().2);
        let mut caps = ids.clone();
        caps.dedup();
        if caps.is_empty() {
            continue;
        }
        let (npc, fpc) = (points / caps.len(), polys / caps.len());
        for (k, &id) in caps.iter().enumerate() {
            let mut parts = Vec::new();
            for (name, per_point, b) in &arrays {
                let (count, per) = if *per_point {
                    (points, npc)
                } else {
                    (polys, fpc)
                };
                let bpe = b.len() / count;
                let mut part = b[bpe * per * k..bpe * per * (k + 1)].to_vec();
                if name == "connectivity" {
                    part = i64s(&part)
                        .iter()
                        .flat_map(|v| (v - (k * npc) as i64 + id * npc as i64).to_le_bytes())
                        .collect();
                } else if name == "offsets" {
                    part = (0..fpc as i64)
                        .flat_map(|j| (3 * (id * fpc as i64 + j + 1)).to_le_bytes())
                        .collect();
                }
                parts.push(part);
            }
            assert!(
                by_capsule.insert(id, parts).is_none(),
                "capsule {id} in two pieces"
            );
        }
    }
    names
        .into_iter()
        .enumerate()
        .map(|(a, (name, per_point))| {
            let data = by_capsule.values().flat_map(|p| p[a].clone()).collect();
            (name, per_point, data)
        })
        .collect()
}

/// Checks a distributed run's files against a serial run's: every file bitwise, except that a
/// snapshot the distributed run wrote is a `.pvti` with per-rank pieces, whose assembled data
/// must be bitwise the serial `.vti`'s (and the `.pvd` series names it).
pub fn assert_same_as_serial(
    serial: &BTreeMap<String, Vec<u8>>,
    dir: &Path,
    whole: [usize; 3],
    what: &str,
) {
    let mut got = files(dir);
    let mut want = serial.clone();
    let mut pieces_seen = 0;
    for (k, v) in serial.iter().filter(|(k, _)| k.ends_with(".vti")) {
        if got.get(k) == Some(v) {
            continue; // written before the distributed part of the run
        }
        let master = dir.join(k).with_extension("pvti");
        assert!(master.exists(), "{what}: no {}", master.display());
        assert!(
            vti_blocks_of(v).1 == assemble_pvti(&master, whole),
            "{what}: the pieces of {} differ from the serial snapshot",
            master.display()
        );
        want.remove(k);
        pieces_seen += 1;
    }
    assert!(
        pieces_seen > 0,
        "{what}: no distributed snapshot to compare"
    );
    let mut membranes = (0, 0);
    for (k, v) in serial
        .iter()
        .filter(|(k, _)| k.ends_with(".vtp") && k.starts_with("vtk"))
    {
        membranes.0 += 1;
        if got.get(k) == Some(v) {
            continue;
        }
        membranes.1 += 1;
        let master = dir.join(k).with_extension("pvtp");
        assert!(master.exists(), "{what}: no {}", master.display());
        assert!(
            vtp_blocks_of(v).2 == assemble_pvtp(&master),
            "{what}: the pieces of {} differ from the serial membranes",
            master.display()
        );
        want.remove(k);
    }
    assert!(
        membranes.0 == 0 || membranes.1 > 0,
        "{what}: no distributed membrane snapshot to compare"
    );
    got.retain(|k, _| {
        !(k.ends_with(".pvti")
            || k.ends_with(".pvtp")
            || k.contains("_r") && (k.ends_with(".vti") || k.ends_with(".vtp")))
    });
    for series in ["fluid.pvd", "membranes.pvd"] {
        if let Some(pvd) = got.get_mut(series) {
            *pvd = String::from_utf8_lossy(pvd)
                .replace(".pvti", ".vti")
                .replace(".pvtp", ".vtp")
                .into_bytes();
        }
    }
    assert_same(&want, &got, what);
}

/// The files of a run without its snapshots (`vtk/`, `fluid.pvd`, `membranes.pvd`) and
/// checkpoints: what a run resumed on other rank counts (whose snapshots mix `.vti`/`.vtp` and
/// `.pvti`/`.pvtp`) must match exactly.
pub fn without_snapshots(mut f: BTreeMap<String, Vec<u8>>) -> BTreeMap<String, Vec<u8>> {
    f.retain(|k, _| {
        !(k.starts_with("vtk")
            || k == "fluid.pvd"
            || k == "membranes.pvd"
            || k.starts_with("checkpoints"))
    });
    f
}

/// Replaces the newest checkpoint of `dir` by one of the same step holding the flow of
/// [`perturbed`] (and its mass as the reference of the drift check), so that the continuation
/// varies along y: a uniform shear alone would hide a broken halo.
pub fn perturb_checkpoint(dir: &Path) {
    let (path, mut ck) = driver::find_checkpoint(dir).unwrap();
    ck.populations = perturbed::<f64>();
    let mut probe = Fluid::<f64>::new(SIZE, 0.8, walls());
    probe.set_raw_populations(&ck.populations, 0).unwrap();
    ck.mass0 = probe.mass();
    std::fs::remove_file(&path).unwrap();
    Checkpoint::write(&ck, &driver::checkpoint_dir(dir)).unwrap();
}
