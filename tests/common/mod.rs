//! Helpers shared by the end-to-end tests that run the `capsflow` binary.

#![allow(dead_code)] // each test crate uses a subset

pub mod distributed;

use std::path::{Path, PathBuf};
use std::process::Command;

/// A small dense box: 36³ between walls, R = 4 capsules (720 faces), Re = 0.1
/// (t* = 192 steps at Ca = 0.2).
pub const DENSE: &str = r#"
[domain]
size = [36, 36, 36]
tau = 1.0
[flow]
reynolds = 0.1
[capsule]
radius = 4.0
mesh = 6
capillary = 0.2
[suspension]
volume_fraction = 0.25
packing = "fcc"
seed = 3
[run]
duration = 1.0
output_every = 0.1
"#;

/// A fresh folder `capsflow-<prefix>-<name>-<pid>` under the system temp dir.
pub fn tmpdir(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("capsflow-{prefix}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Writes `text` to `dir/<name>.toml`, runs `capsflow run` on it into `dir/<name>` with
/// `extra` arguments, asserts success and returns the output folder.
pub fn run(dir: &Path, name: &str, text: &str, extra: &[&str]) -> PathBuf {
    let cfg = dir.join(format!("{name}.toml"));
    std::fs::write(&cfg, text).unwrap();
    let out = dir.join(name);
    let o = Command::new(env!("CARGO_BIN_EXE_capsflow"))
        .arg("run")
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .arg("--quiet")
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "run failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// The run's `summary.json`.
pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// One Skalak capsule (C = 1, k_V = 10 k_S/R) on an icosphere of `n` subdivisions, stretched
/// by `stretch` along x at constant volume, centred at `centre`.
pub fn capsule(
    k_s: f64,
    radius: f64,
    n: usize,
    centre: [f64; 3],
    stretch: f64,
) -> capsflow::membrane::Capsules {
    let mut params = capsflow::membrane::MembraneParams::skalak(k_s, k_s);
    params.k_v = 10.0 * k_s / radius;
    let mut caps = capsflow::membrane::Capsules::new(params).unwrap();
    let t = caps
        .add_template(capsflow::membrane::Mesh::icosphere(n, radius, [0.0; 3]).unwrap())
        .unwrap();
    let x: Vec<[f64; 3]> = caps
        .template(t)
        .mesh
        .vertices
        .iter()
        .map(|v| {
            [
                centre[0] + stretch * v[0],
                centre[1] + v[1] / stretch.sqrt(),
                centre[2] + v[2] / stretch.sqrt(),
            ]
        })
        .collect();
    caps.add_capsule_with_positions(t, x).unwrap();
    caps
}
