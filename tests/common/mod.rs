//! Helpers shared by the end-to-end tests that run the `capsflow` binary.

#![allow(dead_code)] // each test crate uses a subset

pub mod distributed;

use std::path::{Path, PathBuf};
use std::process::Command;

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
