//! The layers of the crate (docs/design.md §6a): every use of another top-level module goes
//! to a lower layer. Read from the sources' `crate::…` paths (comments and test code aside),
//! so a new upward use — a new cycle between top-level modules — fails here with the files
//! that make it. The known upward uses still to be removed are listed with the reason; the
//! list must shrink as they go (a listed edge that no longer exists fails too).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Lowest layer first. A module may use modules of lower layers only.
const LAYERS: &[&[&str]] = &[
    // physics
    &["lattice"],
    &["fluid", "contact"],
    &["ibm", "membrane"],
    // the fluid solver as the run and the immersed boundary see it
    &["solver"],
    // the distributed fluid and the device fluid, both solvers
    &["parallel", "gpu"],
    // formats, placement, build information
    &["io", "placement", "provenance"],
    // input and the one place lattice values are derived
    &["config"],
    &["units"],
    // post-processing (the run fits at its end, so it sits below the run)
    &["analysis"],
    // the run
    &["sim"],
    // outputs and tools over runs
    &["sweep", "render", "bench"],
    &["cli"],
];

/// Upward uses that remain, (from, to, why). None: the list stays for the next one found, which
/// must come with its reason.
const KNOWN_UPWARD: &[(&str, &str, &str)] = &[];

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The top-level modules a source file uses: `crate::name` paths and `use crate::{a, b}`
/// groups, outside comments and `#[cfg(test)]` code.
fn uses(text: &str) -> BTreeSet<String> {
    let code: String = text
        .split("#[cfg(test)]")
        .next()
        .unwrap_or("")
        .lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n");
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = BTreeSet::new();
    for part in code.split("crate::").skip(1) {
        if let Some(group) = part.strip_prefix('{') {
            // The names at the group's own level, up to its closing brace.
            let mut depth = 0;
            let mut start = true;
            for (i, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => start = true,
                    c if start && depth == 0 && !c.is_whitespace() => {
                        out.insert(ident(&group[i..]));
                        start = false;
                    }
                    _ => {}
                }
            }
        } else {
            out.insert(ident(part));
        }
    }
    out
}

#[test]
fn top_level_modules_use_only_lower_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let layer: BTreeMap<&str, usize> = LAYERS
        .iter()
        .enumerate()
        .flat_map(|(k, names)| names.iter().map(move |n| (*n, k)))
        .collect();
    // Every top-level module has a layer.
    let mut modules = BTreeSet::new();
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_stem().unwrap().to_string_lossy().into_owned();
        if (p.is_dir() || p.extension().is_some_and(|x| x == "rs"))
            && name != "lib"
            && name != "main"
        {
            modules.insert(name);
        }
    }
    for m in &modules {
        assert!(
            layer.contains_key(m.as_str()),
            "src/{m}: a top-level module without a layer; add it to LAYERS"
        );
    }
    // Edges from the sources (a module's files named `tests.rs` are its test code).
    let mut files = Vec::new();
    sources(&src, &mut files);
    let mut edges: BTreeMap<(String, String), BTreeSet<String>> = BTreeMap::new();
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if top == "lib" || top == "main" || f.file_name().is_some_and(|n| n == "tests.rs") {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap();
        for to in uses(&text) {
            if to != top && modules.contains(&to) {
                edges
                    .entry((top.clone(), to))
                    .or_default()
                    .insert(rel.display().to_string());
            }
        }
    }
    assert!(edges.len() > 20, "found only {} uses", edges.len());
    let known: BTreeSet<(String, String)> = KNOWN_UPWARD
        .iter()
        .map(|(a, b, _)| (a.to_string(), b.to_string()))
        .collect();
    let mut upward = Vec::new();
    for ((from, to), files) in &edges {
        if layer[to.as_str()] >= layer[from.as_str()]
            && !known.contains(&(from.clone(), to.clone()))
        {
            upward.push(format!(
                "{from} uses {to} (a layer not below it) in {}",
                files.iter().cloned().collect::<Vec<_>>().join(", ")
            ));
        }
    }
    assert!(
        upward.is_empty(),
        "uses against the layers (docs/design.md §6a):\n{}",
        upward.join("\n")
    );
    for (from, to) in &known {
        assert!(
            edges.contains_key(&(from.clone(), to.clone())),
            "{from} no longer uses {to}: remove it from KNOWN_UPWARD"
        );
    }
}

#[test]
fn uses_are_read_from_paths_and_groups_not_comments() {
    let text = "use crate::fluid::Fluid;\nuse crate::{ibm::{self, kernel}, io};\n// crate::sim is a comment\nfn f() { crate::units::x(); }\n#[cfg(test)]\nmod tests { use crate::cli; }\n";
    let got: Vec<String> = uses(text).into_iter().collect();
    assert_eq!(got, ["fluid", "ibm", "io", "units"]);
}

/// No string literal on one source line holds a run of spaces between words: the trace of a
/// message broken over lines without its `\` continuation, which prints the next line's
/// indentation in the middle of a sentence.
#[test]
fn messages_have_no_lost_line_continuations() {
    let mut files = Vec::new();
    sources(
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/src")),
        &mut files,
    );
    let mut bad = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        for (n, line) in text.lines().enumerate() {
            let code = line.trim_start();
            if code.starts_with("//") {
                continue;
            }
            // The quoted pieces of the line (odd-numbered fields between quotes).
            for (k, piece) in code.split('"').enumerate() {
                let inner = piece.trim();
                if k % 2 == 1 && !inner.is_empty() && inner.contains("        ") {
                    bad.push(format!("{}:{}: {}", f.display(), n + 1, code));
                }
            }
        }
    }
    assert!(
        bad.is_empty(),
        "runs of spaces inside messages:\n{}",
        bad.join("\n")
    );
}
