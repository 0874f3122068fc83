//! Property tests of the input readers (issue 7): the configuration parser, the mesh readers
//! and the checkpoint reader, on arbitrary input and on mutated valid input, never panic; bad
//! configurations get a message naming a key or a TOML parse location, damaged checkpoints
//! are always rejected.
//!
//! Seeds are random on every run (proptest's default), so CI keeps exploring; a failure
//! prints the minimal input, which then becomes a regression test here (as
//! `missing_fields_name_their_key` did). `PROPTEST_CASES` does not apply: the case counts are
//! set per block to keep the file under a few seconds.

use capsflow::io::checkpoint::Checkpoint;
use capsflow::membrane::{mesh_io, Mesh};
use proptest::prelude::*;

const FLUID: &str = "[domain]\nsize = [8, 6, 10]\ntau = 0.8\n\n[flow]\nshear_rate = 1e-3\n\n\
[run]\nsteps = 100\noutput_every = 10\n";
const CAPSULE: &str = "[domain]\nsize = [24, 24, 24]\nprecision = \"f32\"\n[flow]\nreynolds = 0.05\n\
[capsule]\nradius = 4.0\nmesh = 6\ncapillary = 0.2\nboussinesq = 1.0\ncentres = [[11.5, 11.5, 11.5]]\n\
[run]\nduration = 2.0\noutput_every = 0.1\ncheckpoint_every = 0.5\n[stability]\nmax_mach = 0.2\n";

const KEYS: [&str; 26] = [
    "domain.size",
    "domain.tau",
    "domain.boundary_z",
    "domain.precision",
    "domain.streaming",
    "flow.reynolds",
    "flow.shear_rate",
    "flow.initial",
    "flow.body_force",
    "flow.allow_high_mach",
    "run.steps",
    "run.duration",
    "run.output_every",
    "run.vtk_every",
    "run.checkpoint_every",
    "capsule.radius",
    "capsule.mesh",
    "capsule.capillary",
    "capsule.boussinesq",
    "capsule.maxwell_modulus",
    "capsule.bending",
    "capsule.centres",
    "contact.range",
    "contact.strength",
    "ibm.kernel",
    "stability.density_band",
];

/// A TOML value of any type, odd ones included.
fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:?}")),
        any::<i64>().prop_map(|v| v.to_string()),
        (-3i32..3, 0u8..10).prop_map(|(e, m)| format!("{m}e{e}")),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("true".to_string()),
        "\"[a-z0-9_]{0,8}\"",
        prop::collection::vec(-5.0f64..40.0, 0..5).prop_map(|v| format!("{v:?}")),
        prop::collection::vec(0u64..40, 0..5).prop_map(|v| format!("{v:?}")),
        Just("[[1, 2], [3]]".to_string()),
        Just("{}".to_string()),
        Just("18446744073709551616".to_string()),
    ]
}

/// An edit of a text or byte buffer.
#[derive(Clone, Debug)]
enum Edit {
    Set(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Truncate(usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(k, b)| Edit::Set(k, b)),
        (
            any::<usize>(),
            prop::sample::select(b"=[]\"\n.,0-e#{}".to_vec())
        )
            .prop_map(|(k, b)| Edit::Insert(k, b)),
        any::<usize>().prop_map(Edit::Delete),
        any::<usize>().prop_map(Edit::Truncate),
    ];
    prop::collection::vec(edit, 1..5)
}

fn apply(mut b: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        if b.is_empty() {
            break;
        }
        let n = b.len();
        match *e {
            Edit::Set(k, v) => b[k % n] = v,
            Edit::Insert(k, v) => b.insert(k % (n + 1), v),
            Edit::Delete(k) => {
                b.remove(k % n);
            }
            Edit::Truncate(k) => b.truncate(k % n),
        }
    }
    b
}

/// Parses a configuration; a failure must say where: a key (with its line or `--set`) or the
/// TOML parse location.
fn check_config(text: &str, sets: &[String]) -> Result<(), TestCaseError> {
    match capsflow::config::parse(text, "fuzz.toml", sets) {
        Ok(l) => {
            let _ = capsflow::units::Derived::from_config(&l.config);
        }
        Err(e) => {
            let m = e.0;
            let located = (m.contains("config key `")
                && (m.contains("line ") || m.contains("--set") || m.contains("not set")))
                || m.contains("TOML parse error at line")
                || m.starts_with("--set `");
            prop_assert!(located, "message names no key or location: {m}");
            prop_assert!(!m.contains("config key `.`"), "no key named: {m}");
        }
    }
    Ok(())
}

/// Found by the fuzzer: a missing field was reported as ``config key `.` `` or with the section
/// alone (`capsule`), not as the key that is missing.
#[test]
fn missing_fields_name_their_key() {
    let e = capsflow::config::parse("[domain]\nsize = [4, 4, 4]\n", "t.toml", &[])
        .unwrap_err()
        .0;
    assert!(
        e.starts_with("config key `run`") && e.contains("missing field `run`"),
        "{e}"
    );
    let text = CAPSULE.replace("radius = 4.0\n", "");
    let e = capsflow::config::parse(&text, "t.toml", &[]).unwrap_err().0;
    assert!(
        e.starts_with("config key `capsule.radius`") && e.contains("not set"),
        "{e}"
    );
}

fn configs() -> impl Strategy<Value = &'static str> {
    prop::sample::select(vec![FLUID, CAPSULE])
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn config_parser_on_arbitrary_text(text in "\\PC{0,200}", toml_ish in "[\\[\\]a-z_.=\" 0-9\n,-]{0,200}") {
        check_config(&text, &[])?;
        check_config(&toml_ish, &[])?;
    }

    /// Byte edits of a valid file, with and without overrides of odd values on top.
    #[test]
    fn config_parser_on_mutated_configurations(
        base in configs(),
        e in edits(),
        sets in prop::collection::vec((prop::sample::select(KEYS.to_vec()), toml_value()), 0..3),
    ) {
        let text = String::from_utf8_lossy(&apply(base.as_bytes().to_vec(), &e)).into_owned();
        let sets: Vec<String> = sets.iter().map(|(k, v)| format!("{k}={v}")).collect();
        check_config(&text, &sets)?;
    }

    #[test]
    fn config_parser_on_random_values_of_valid_keys(
        base in configs(),
        sets in prop::collection::vec((prop::sample::select(KEYS.to_vec()), toml_value()), 1..4),
        in_text in any::<bool>(),
    ) {
        if in_text {
            // The values written into the file itself, replacing the key's line or appended
            // to its section.
            let mut text = base.to_string();
            for (key, v) in &sets {
                let (section, leaf) = key.split_once('.').unwrap();
                let lines: Vec<String> = text.lines().map(String::from).collect();
                let mut out = Vec::new();
                let (mut current, mut done) = (String::new(), false);
                for l in lines {
                    if l.starts_with('[') {
                        if current == section && !done {
                            out.push(format!("{leaf} = {v}"));
                            done = true;
                        }
                        current = l.trim_matches(|c| c == '[' || c == ']').to_string();
                    } else if current == section && l.split('=').next().unwrap().trim() == leaf {
                        out.push(format!("{leaf} = {v}"));
                        done = true;
                        continue;
                    }
                    out.push(l);
                }
                if !done {
                    if current != section {
                        out.push(format!("[{section}]"));
                    }
                    out.push(format!("{leaf} = {v}"));
                }
                text = out.join("\n") + "\n";
            }
            check_config(&text, &[])?;
        } else {
            let sets: Vec<String> = sets.iter().map(|(k, v)| format!("{k}={v}")).collect();
            check_config(base, &sets)?;
        }
    }
}

// ---- meshes -------------------------------------------------------------------------------

fn mesh_files() -> Vec<(&'static str, Vec<u8>)> {
    let m = Mesh::icosphere(2, 1.5, [0.0; 3]).unwrap();
    let mut off = Vec::new();
    mesh_io::write_off(&m, &mut off).unwrap();
    let mut obj = Vec::new();
    mesh_io::write_obj(&m, &mut obj).unwrap();
    let corners = |f: &[u32; 3]| f.map(|i| m.vertices[i as usize]);
    let mut stl = String::from("solid s\n");
    for f in &m.faces {
        stl += "facet normal 0 0 0\nouter loop\n";
        for v in corners(f) {
            stl += &format!("vertex {} {} {}\n", v[0], v[1], v[2]);
        }
        stl += "endloop\nendfacet\n";
    }
    stl += "endsolid s\n";
    let mut stl_bin = vec![0u8; 80];
    stl_bin.extend_from_slice(&(m.faces.len() as u32).to_le_bytes());
    for f in &m.faces {
        stl_bin.extend_from_slice(&[0u8; 12]);
        for v in corners(f) {
            for x in v {
                stl_bin.extend_from_slice(&(x as f32).to_le_bytes());
            }
        }
        stl_bin.extend_from_slice(&[0u8; 2]);
    }
    let header = |format: &str| {
        format!(
            "ply\nformat {format} 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\n\
             element face {}\nproperty list uchar int vertex_indices\nend_header\n",
            m.vertices.len(),
            m.faces.len()
        )
    };
    let mut ply = header("ascii");
    for v in &m.vertices {
        ply += &format!("{} {} {}\n", v[0], v[1], v[2]);
    }
    for f in &m.faces {
        ply += &format!("3 {} {} {}\n", f[0], f[1], f[2]);
    }
    let mut ply_bin = header("binary_little_endian").into_bytes();
    for v in &m.vertices {
        for x in v {
            ply_bin.extend_from_slice(&x.to_le_bytes());
        }
    }
    for f in &m.faces {
        ply_bin.push(3);
        for i in f {
            ply_bin.extend_from_slice(&(*i as i32).to_le_bytes());
        }
    }
    vec![
        ("off", off),
        ("obj", obj),
        ("stl", stl.into_bytes()),
        ("stl", stl_bin),
        ("ply", ply.into_bytes()),
        ("ply", ply_bin),
    ]
}

fn read(format: &str, b: &[u8]) -> Result<Mesh, capsflow::membrane::MeshError> {
    match format {
        "off" => mesh_io::read_off(b),
        "obj" => mesh_io::read_obj(b),
        "stl" => mesh_io::read_stl(b),
        _ => mesh_io::read_ply(b),
    }
}

/// Reads with one format; a mesh that comes back is validated and normalised as a run would,
/// which must not panic either.
fn survive(format: &str, b: &[u8]) {
    if let Ok(m) = read(format, b) {
        let _ = m.normalised(4.0, [1.0, 2.0, 3.0]);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mesh_readers_on_arbitrary_bytes(
        b in prop::collection::vec(any::<u8>(), 0..600),
        prefix in prop::sample::select(vec!["", "OFF\n", "ply\nformat ascii 1.0\n", "solid x\n", "v 0 0 0\n"]),
    ) {
        let mut data = prefix.as_bytes().to_vec();
        data.extend_from_slice(&b);
        for format in ["off", "obj", "stl", "ply"] {
            survive(format, &data);
        }
    }

    #[test]
    fn mesh_readers_on_mutated_files(which in 0usize..6, e in edits(), flips in prop::collection::vec((any::<usize>(), any::<u8>()), 0..4)) {
        let files = mesh_files();
        let (format, valid) = &files[which];
        prop_assert!(read(format, valid).is_ok());
        let mut b = apply(valid.clone(), &e);
        let n = b.len();
        for (k, x) in flips {
            if n > 0 {
                b[k % n] ^= x;
            }
        }
        survive(format, &b);
    }
}

// ---- checkpoints --------------------------------------------------------------------------

fn checkpoint() -> Checkpoint {
    Checkpoint {
        step: 240,
        mass0: 1440.0,
        config: FLUID.into(),
        base: "/tmp".into(),
        precision: "f64".into(),
        size: [2, 3, 4],
        populations: (0..19 * 24 * 8).map(|i| (i * 7 % 251) as u8).collect(),
        positions: vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.5]],
        maxwell: vec![0.25; 12],
        slip: vec![[1e-4, 0.0, -2e-4], [0.0; 3]],
        hinges: vec![0.5, -0.125],
        last_interpolated: vec![[1e-3, -2e-3, 0.0], [0.0; 3]],
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4000, failure_persistence: None, ..ProptestConfig::default() })]

    /// A burst of up to 4 changed bytes anywhere (CRC-32 detects every burst of ≤ 32 bits) or a
    /// truncation: always an error, never a panic.
    #[test]
    fn damaged_checkpoints_are_rejected(at in any::<usize>(), burst in prop::collection::vec(1u8..=255, 1..=4), cut in any::<usize>(), truncate in any::<bool>()) {
        let good = checkpoint().to_bytes();
        prop_assert_eq!(Checkpoint::from_bytes(&good).unwrap(), checkpoint());
        let mut b = good.clone();
        if truncate {
            b.truncate(cut % b.len());
        } else {
            let start = at % (b.len() - burst.len());
            for (k, x) in burst.iter().enumerate() {
                b[start + k] ^= x;
            }
        }
        prop_assert!(Checkpoint::from_bytes(&b).is_err());
    }

    /// Arbitrary bytes, and arbitrary payloads behind a valid header and checksum (where the
    /// section lengths are garbage): errors, never panics, never huge allocations.
    #[test]
    fn checkpoint_reader_on_arbitrary_payloads(payload in prop::collection::vec(any::<u8>(), 0..400), sealed in any::<bool>()) {
        let b = if sealed {
            let mut b = capsflow::io::checkpoint::MAGIC.to_vec();
            b.extend_from_slice(&capsflow::io::checkpoint::VERSION.to_le_bytes());
            b.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
            b.extend_from_slice(&(payload.len() as u64).to_le_bytes());
            b.extend_from_slice(&payload);
            b
        } else {
            payload
        };
        let _ = Checkpoint::from_bytes(&b);
    }

    /// A valid checkpoint with a few payload bytes changed (often inside the section lengths)
    /// and possibly cut short, then sealed again with a correct length and checksum, so that
    /// the section parser itself meets the damage: an error or a checkpoint, never a panic.
    #[test]
    fn resealed_damaged_checkpoints_never_panic(
        damage in prop::collection::vec((0usize..120, any::<u8>()), 1..4),
        cut in prop::option::of(any::<usize>()),
    ) {
        const HEADER: usize = 24; // magic, version, CRC-32, payload length (io::checkpoint)
        let mut d = checkpoint().to_bytes();
        for (k, v) in damage {
            d[HEADER + k] = v;
        }
        if let Some(c) = cut {
            d.truncate(HEADER + c % (d.len() - HEADER));
        }
        let crc = crc32fast::hash(&d[HEADER..]);
        d[12..16].copy_from_slice(&crc.to_le_bytes());
        let len = (d.len() - HEADER) as u64;
        d[16..24].copy_from_slice(&len.to_le_bytes());
        let _ = Checkpoint::from_bytes(&d);
    }
}
