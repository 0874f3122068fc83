//! Checkpoints: the complete state of a run, enough to continue it bitwise (issue 7).
//!
//! **Format** (all integers little-endian):
//!
//! ```text
//! header (24 bytes):  magic b"CAPSCKPT" | u32 version (= 3) | u32 CRC-32 of the payload
//!                     | u64 payload length
//! payload, in order:  u64 step | f64 initial fluid mass (the drift reference)
//!                     | str resolved [input] table (TOML) | str base folder of relative paths
//!                     | str precision ("f64"/"f32") | 3 × u64 lattice size
//!                     | bytes populations (shifted f*, storage precision, direction-major)
//!                     | f64s node positions (x, y, z per node) | f64s Maxwell states (6 per face)
//!                     | f64s slip of the last semi-implicit move (x, y, z per node, or none)
//!                     | f64s hinge states of the bending viscosity (moment, last angle per
//!                       hinge, or none)
//! str, bytes:         u64 length, then the bytes (str: UTF-8)
//! f64s:               u64 count, then the values
//! ```
//!
//! Version 1 (before 2026-12-21) had no slip section; it is still read, with an empty slip, and
//! such a run continues with the explicit start of its next solve instead of the warm one
//! (the same move to the solver's tolerance, not bit for bit). Versions 1 and 2 have no hinge
//! section; they read with none, and the run starts the hinge states at rest, which changes
//! nothing unless `capsule.hinge_viscosity` is on.
//!
//! The force field is not stored: the run clears and rebuilds it before every step, and a
//! checkpoint is taken only after a complete step. Files are written to a temporary name,
//! fsynced, renamed to `ckpt_<step>.bin` (and the folder fsynced), so a checkpoint is either
//! whole or absent; the reader checks magic, version, length and checksum and returns an error —
//! never panics — on truncated, damaged or foreign files.

use std::fs::File;
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};

/// The first bytes of every checkpoint.
pub const MAGIC: &[u8; 8] = b"CAPSCKPT";
/// The format version this build writes (it reads this one and version 1).
pub const VERSION: u32 = 4;
const HEADER: usize = 24;
/// Checkpoints kept in `DIR/checkpoints/` (older ones are removed).
pub const KEEP: usize = 3;

/// Why a checkpoint could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("reading {0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error("not a capsflow checkpoint (bad magic bytes)")]
    Magic,
    #[error("checkpoint format version {0}, this build reads versions 1 to {VERSION}")]
    Version(u32),
    #[error("truncated: {got} bytes, the header announces {expected}")]
    Truncated { got: usize, expected: usize },
    #[error(
        "checksum mismatch (stored {stored:08x}, computed {computed:08x}): the file is damaged"
    )]
    Checksum { stored: u32, computed: u32 },
    #[error("malformed payload: {0}")]
    Malformed(String),
}

/// Everything a run needs to continue.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// The last completed step.
    pub step: u64,
    /// Total fluid mass at step 0 (reference of the mass-drift check).
    pub mass0: f64,
    /// The configuration as run: the `[input]` table of `config.resolved.toml`, as TOML.
    pub config: String,
    /// Folder that relative paths of the configuration (mesh files) are relative to.
    pub base: String,
    /// Storage precision of `populations`.
    pub precision: String,
    pub size: [u64; 3],
    /// [`crate::fluid::Fluid::export_populations`].
    pub populations: Vec<u8>,
    pub positions: Vec<[f64; 3]>,
    /// [`crate::membrane::Capsules::export_viscous_state`].
    pub maxwell: Vec<f64>,
    /// [`crate::membrane::Capsules::slip`]: the warm start of the next semi-implicit move
    /// (empty where there is none).
    pub slip: Vec<[f64; 3]>,
    /// [`crate::membrane::Capsules::export_hinge_state`] (empty where there is none).
    pub hinges: Vec<f64>,
    /// [`crate::membrane::Capsules::last_interpolated`]: the velocity of the last step that
    /// the next two-step mean needs (empty where there is none; version 4 on).
    pub last_interpolated: Vec<[f64; 3]>,
}

fn put_u64(out: &mut impl Write, v: u64) -> std::io::Result<()> {
    out.write_all(&v.to_le_bytes())
}
fn put_bytes(out: &mut impl Write, b: &[u8]) -> std::io::Result<()> {
    put_u64(out, b.len() as u64)?;
    out.write_all(b)
}
fn put_f64s(out: &mut impl Write, v: &[f64]) -> std::io::Result<()> {
    put_u64(out, v.len() as u64)?;
    for x in v {
        out.write_all(&x.to_le_bytes())?;
    }
    Ok(())
}

/// A writer that checksums and counts what passes through it (the payload is streamed to
/// the file, not assembled in memory: a 128³ f64 lattice is 320 MB).
struct Sealing<W: Write> {
    inner: W,
    crc: crc32fast::Hasher,
    len: u64,
}

impl<W: Write> Write for Sealing<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.crc.update(&buf[..n]);
        self.len += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

fn header(crc: u32, len: u64) -> [u8; HEADER] {
    let mut h = [0u8; HEADER];
    h[..8].copy_from_slice(MAGIC);
    h[8..12].copy_from_slice(&VERSION.to_le_bytes());
    h[12..16].copy_from_slice(&crc.to_le_bytes());
    h[16..24].copy_from_slice(&len.to_le_bytes());
    h
}

/// A cursor over the payload whose reads fail instead of panicking.
struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], CheckpointError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| {
                CheckpointError::Malformed(format!(
                    "{what}: {n} bytes at offset {} run past the end ({})",
                    self.at,
                    self.b.len()
                ))
            })?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u64(&mut self, what: &str) -> Result<u64, CheckpointError> {
        let s = self.take(8, what)?;
        Ok(u64::from_le_bytes(s.try_into().expect("8 bytes")))
    }
    fn f64(&mut self, what: &str) -> Result<f64, CheckpointError> {
        Ok(f64::from_bits(self.u64(what)?))
    }
    fn len(&mut self, what: &str, unit: usize) -> Result<usize, CheckpointError> {
        let n = self.u64(what)?;
        let left = (self.b.len() - self.at) as u64;
        if n.checked_mul(unit as u64).is_none_or(|bytes| bytes > left) {
            return Err(CheckpointError::Malformed(format!(
                "{what}: length {n} exceeds the {left} bytes left"
            )));
        }
        Ok(n as usize)
    }
    fn bytes(&mut self, what: &str) -> Result<&'a [u8], CheckpointError> {
        let n = self.len(what, 1)?;
        self.take(n, what)
    }
    fn string(&mut self, what: &str) -> Result<String, CheckpointError> {
        let b = self.bytes(what)?;
        String::from_utf8(b.to_vec())
            .map_err(|_| CheckpointError::Malformed(format!("{what} is not UTF-8")))
    }
    fn f64s(&mut self, what: &str) -> Result<Vec<f64>, CheckpointError> {
        let n = self.len(what, 8)?;
        let s = self.take(8 * n, what)?;
        Ok(s.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect())
    }
}

impl Checkpoint {
    /// Writes the payload sections; returns the payload's CRC-32 and length.
    fn write_payload<W: Write>(&self, w: W) -> std::io::Result<(u32, u64, W)> {
        let mut p = Sealing {
            inner: w,
            crc: crc32fast::Hasher::new(),
            len: 0,
        };
        put_u64(&mut p, self.step)?;
        put_u64(&mut p, self.mass0.to_bits())?;
        put_bytes(&mut p, self.config.as_bytes())?;
        put_bytes(&mut p, self.base.as_bytes())?;
        put_bytes(&mut p, self.precision.as_bytes())?;
        for n in self.size {
            put_u64(&mut p, n)?;
        }
        put_bytes(&mut p, &self.populations)?;
        put_f64s(&mut p, self.positions.as_flattened())?;
        put_f64s(&mut p, &self.maxwell)?;
        put_f64s(&mut p, self.slip.as_flattened())?;
        put_f64s(&mut p, &self.hinges)?;
        put_f64s(&mut p, self.last_interpolated.as_flattened())?;
        p.flush()?;
        Ok((p.crc.finalize(), p.len, p.inner))
    }

    /// The file's bytes: header and payload.
    pub fn to_bytes(&self) -> Vec<u8> {
        let out = vec![0u8; HEADER];
        let (crc, len, mut out) = self.write_payload(out).expect("writing to memory");
        out[..HEADER].copy_from_slice(&header(crc, len));
        out
    }

    /// Parses and verifies a checkpoint file's bytes.
    pub fn from_bytes(b: &[u8]) -> Result<Self, CheckpointError> {
        if b.len() < MAGIC.len() || &b[..MAGIC.len()] != MAGIC {
            return Err(CheckpointError::Magic);
        }
        if b.len() < HEADER {
            return Err(CheckpointError::Truncated {
                got: b.len(),
                expected: HEADER,
            });
        }
        let version = u32::from_le_bytes(b[8..12].try_into().expect("4 bytes"));
        if !(1..=VERSION).contains(&version) {
            return Err(CheckpointError::Version(version));
        }
        let stored = u32::from_le_bytes(b[12..16].try_into().expect("4 bytes"));
        let len = u64::from_le_bytes(b[16..24].try_into().expect("8 bytes"));
        let expected = (HEADER as u64).saturating_add(len);
        if b.len() as u64 != expected {
            return Err(CheckpointError::Truncated {
                got: b.len(),
                expected: usize::try_from(expected).unwrap_or(usize::MAX),
            });
        }
        let payload = &b[HEADER..];
        let computed = crc32fast::hash(payload);
        if computed != stored {
            return Err(CheckpointError::Checksum { stored, computed });
        }
        let mut r = Reader { b: payload, at: 0 };
        let step = r.u64("step")?;
        let mass0 = r.f64("initial mass")?;
        let config = r.string("configuration")?;
        let base = r.string("base folder")?;
        let precision = r.string("precision")?;
        let size = [r.u64("size")?, r.u64("size")?, r.u64("size")?];
        let populations = r.bytes("populations")?.to_vec();
        let xyz = r.f64s("positions")?;
        if xyz.len() % 3 != 0 {
            return Err(CheckpointError::Malformed(format!(
                "{} position values is not a multiple of 3",
                xyz.len()
            )));
        }
        let positions = xyz.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let maxwell = r.f64s("Maxwell states")?;
        let slip = if version >= 2 {
            let s = r.f64s("slip")?;
            if s.len() % 3 != 0 {
                return Err(CheckpointError::Malformed(format!(
                    "{} slip values is not a multiple of 3",
                    s.len()
                )));
            }
            s.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
        } else {
            Vec::new()
        };
        let hinges = if version >= 3 {
            let h = r.f64s("hinge states")?;
            if h.len() % 2 != 0 {
                return Err(CheckpointError::Malformed(format!(
                    "{} hinge-state values is not a multiple of 2",
                    h.len()
                )));
            }
            h
        } else {
            Vec::new()
        };
        let last_interpolated = if version >= 4 {
            let s = r.f64s("last interpolated velocities")?;
            if s.len() % 3 != 0 {
                return Err(CheckpointError::Malformed(format!(
                    "{} interpolated-velocity values is not a multiple of 3",
                    s.len()
                )));
            }
            s.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
        } else {
            Vec::new()
        };
        if r.at != payload.len() {
            return Err(CheckpointError::Malformed(format!(
                "{} bytes after the last section",
                payload.len() - r.at
            )));
        }
        Ok(Self {
            step,
            mass0,
            config,
            base,
            precision,
            size,
            populations,
            positions,
            maxwell,
            slip,
            hinges,
            last_interpolated,
        })
    }

    /// Reads and verifies a checkpoint file.
    pub fn read(path: &Path) -> Result<Self, CheckpointError> {
        let b = std::fs::read(path).map_err(|e| CheckpointError::Io(path.into(), e))?;
        Self::from_bytes(&b)
    }

    /// Writes `dir/ckpt_<step>.bin` atomically (temporary file, fsync, rename, fsync of the
    /// folder) and removes all but the newest [`KEEP`] checkpoints; returns the path.
    pub fn write(&self, dir: &Path) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join(file_name(self.step));
        let tmp = dir.join(format!("{}.tmp", file_name(self.step)));
        {
            let mut f = File::create(&tmp)?;
            f.write_all(&[0u8; HEADER])?;
            let (crc, len, w) = self.write_payload(std::io::BufWriter::new(f))?;
            let mut f = w.into_inner().map_err(|e| e.into_error())?;
            f.seek(std::io::SeekFrom::Start(0))?;
            f.write_all(&header(crc, len))?;
            f.sync_all()?;
        }
        std::fs::rename(&tmp, &path)?;
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        for (_, old) in list(dir)?.into_iter().skip(KEEP) {
            let _ = std::fs::remove_file(old);
        }
        Ok(path)
    }
}

/// `ckpt_<step>.bin`, the step zero-padded so that names sort like steps.
pub fn file_name(step: u64) -> String {
    format!("ckpt_{step:012}.bin")
}

/// The checkpoint files of `dir` as (step, path), newest first (by the step in the name).
pub fn list(dir: &Path) -> std::io::Result<Vec<(u64, PathBuf)>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        if let Some(step) = name
            .strip_prefix("ckpt_")
            .and_then(|s| s.strip_suffix(".bin"))
            .and_then(|s| s.parse::<u64>().ok())
        {
            out.push((step, e.path()));
        }
    }
    out.sort_by_key(|e| std::cmp::Reverse(e.0));
    Ok(out)
}

/// What [`newest_valid`] found: the checkpoint used, if any, and the newer ones skipped.
pub type Found = (
    Option<(PathBuf, Checkpoint)>,
    Vec<(PathBuf, CheckpointError)>,
);

/// The newest checkpoint of `dir` that reads and verifies; damaged newer ones are reported in
/// the returned list of (path, error) and skipped.
pub fn newest_valid(dir: &Path) -> std::io::Result<Found> {
    let mut skipped = Vec::new();
    for (_, path) in list(dir)? {
        match Checkpoint::read(&path) {
            Ok(c) => return Ok((Some((path, c)), skipped)),
            Err(e) => skipped.push((path, e)),
        }
    }
    Ok((None, skipped))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        Checkpoint {
            step: 1234,
            mass0: 13824.000000001,
            config: "[domain]\nsize = [4, 4, 4]\n".into(),
            base: "/tmp/x".into(),
            precision: "f64".into(),
            size: [4, 4, 4],
            populations: (0..19 * 64 * 8).map(|i| (i * 7 % 251) as u8).collect(),
            positions: vec![[1.0, 2.0, 3.5], [-0.25, f64::MIN_POSITIVE, 7.0]],
            maxwell: vec![0.1, 0.2, 0.3, 1.0, 0.0, 1.0],
            slip: vec![[1e-3, -2e-4, 0.0], [0.0, 5e-5, -1e-6]],
            hinges: vec![0.5, 0.25, -1e-3, 0.125],
            last_interpolated: vec![[2e-3, 0.0, -1e-5], [-3e-4, 1e-6, 0.0]],
        }
    }

    /// A version-3 file (no interpolated velocities) still reads, with none.
    #[test]
    fn reads_version_3_without_the_interpolated_velocities() {
        let c = Checkpoint {
            last_interpolated: Vec::new(),
            ..sample()
        };
        let b = c.to_bytes();
        // version 4 with none ends with their zero count: drop it, re-seal as 3
        let payload = &b[HEADER..b.len() - 8];
        let mut v3 = header(crc32fast::hash(payload), payload.len() as u64).to_vec();
        v3[8..12].copy_from_slice(&3u32.to_le_bytes());
        v3.extend_from_slice(payload);
        assert_eq!(Checkpoint::from_bytes(&v3).unwrap(), c);
        let mut wrong = v3.clone();
        wrong[8..12].copy_from_slice(&4u32.to_le_bytes());
        assert!(Checkpoint::from_bytes(&wrong).is_err());
    }

    /// A version-2 file (no hinge section) still reads, with no hinge states.
    #[test]
    fn reads_version_2_without_the_hinge_states() {
        let c = Checkpoint {
            hinges: Vec::new(),
            last_interpolated: Vec::new(),
            ..sample()
        };
        let b = c.to_bytes();
        // version 4 with no hinge states and no interpolated velocities ends with two zero
        // counts: drop them, re-seal as 2
        let payload = &b[HEADER..b.len() - 16];
        let mut v2 = header(crc32fast::hash(payload), payload.len() as u64).to_vec();
        v2[8..12].copy_from_slice(&2u32.to_le_bytes());
        v2.extend_from_slice(payload);
        assert_eq!(Checkpoint::from_bytes(&v2).unwrap(), c);
        let mut wrong = v2.clone();
        wrong[8..12].copy_from_slice(&3u32.to_le_bytes());
        assert!(Checkpoint::from_bytes(&wrong).is_err());
    }

    /// A version-1 file (no slip section) still reads, with an empty slip.
    #[test]
    fn reads_version_1_without_the_slip() {
        let c = Checkpoint {
            slip: Vec::new(),
            hinges: Vec::new(),
            last_interpolated: Vec::new(),
            ..sample()
        };
        let b = c.to_bytes();
        // version 4 with an empty slip, no hinges and no interpolated velocities ends with
        // three zero counts: drop them, re-seal as version 1
        let payload = &b[HEADER..b.len() - 24];
        let mut v1 = header(crc32fast::hash(payload), payload.len() as u64).to_vec();
        v1[8..12].copy_from_slice(&1u32.to_le_bytes());
        v1.extend_from_slice(payload);
        assert_eq!(Checkpoint::from_bytes(&v1).unwrap(), c);
        // and a version-2 reader does not take a version-1 payload as version 2
        let mut wrong = v1.clone();
        wrong[8..12].copy_from_slice(&2u32.to_le_bytes());
        assert!(Checkpoint::from_bytes(&wrong).is_err());
    }

    #[test]
    fn round_trips_exactly() {
        let c = sample();
        let b = c.to_bytes();
        assert_eq!(&b[..8], MAGIC);
        assert_eq!(Checkpoint::from_bytes(&b).unwrap(), c);
    }

    #[test]
    fn truncated_damaged_and_foreign_files_are_errors() {
        let b = sample().to_bytes();
        // Every truncation, including inside the header.
        for n in 0..b.len() {
            assert!(Checkpoint::from_bytes(&b[..n]).is_err(), "truncated at {n}");
        }
        // Every single-byte flip is caught (magic, version, checksum, length or payload).
        for k in 0..b.len() {
            let mut d = b.clone();
            d[k] ^= 0x10;
            assert!(Checkpoint::from_bytes(&d).is_err(), "flip at {k}");
        }
        let mut d = b.clone();
        d[100] ^= 1;
        assert!(matches!(
            Checkpoint::from_bytes(&d),
            Err(CheckpointError::Checksum { .. })
        ));
        assert!(matches!(
            Checkpoint::from_bytes(b"<?xml version=\"1.0\"?> not a checkpoint at all"),
            Err(CheckpointError::Magic)
        ));
        let mut v5 = b.clone();
        v5[8] = 5;
        assert!(matches!(
            Checkpoint::from_bytes(&v5),
            Err(CheckpointError::Version(5))
        ));
        // A foreign payload with a valid header and checksum: lengths that run past the end.
        let mut f = b[..24].to_vec();
        let payload: Vec<u8> = [u64::MAX.to_le_bytes(); 8].concat();
        f[12..16].copy_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        f[16..24].copy_from_slice(&(payload.len() as u64).to_le_bytes());
        f.extend_from_slice(&payload);
        let e = Checkpoint::from_bytes(&f).unwrap_err();
        assert!(matches!(e, CheckpointError::Malformed(_)), "{e}");
        // A huge announced length.
        let mut h = b.clone();
        h[16..24].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(Checkpoint::from_bytes(&h).is_err());
    }

    #[test]
    fn writes_atomically_keeps_the_last_three_and_falls_back() {
        let dir = std::env::temp_dir().join(format!("capsflow-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut c = sample();
        for step in [10, 20, 30, 40, 50] {
            c.step = step;
            c.write(&dir).unwrap();
        }
        let steps: Vec<u64> = list(&dir).unwrap().iter().map(|x| x.0).collect();
        assert_eq!(steps, vec![50, 40, 30]);
        assert!(std::fs::read_dir(&dir).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .ends_with(".tmp")));
        // Damage the newest: the one before is used, the damage reported.
        let newest = dir.join(file_name(50));
        let mut b = std::fs::read(&newest).unwrap();
        let k = b.len() / 2;
        b[k] ^= 0xff;
        std::fs::write(&newest, b).unwrap();
        let (found, skipped) = newest_valid(&dir).unwrap();
        assert_eq!(found.unwrap().1.step, 40);
        assert_eq!(skipped.len(), 1);
        assert!(
            skipped[0].1.to_string().contains("checksum"),
            "{}",
            skipped[0].1
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
