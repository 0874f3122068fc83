//! Parameter sweeps (`capsflow sweep`, issue 6): one base configuration, lists of values for any
//! of its fields, one run folder per combination, and `summary.csv` with a row per finished run.
//!
//! ```toml
//! base = "single_capsule.toml"          # relative to this file, or absolute
//!
//! [grid]                                # the cartesian product of these lists
//! "capsule.capillary" = [0.1, 0.2]      # dotted configuration keys (quoted), as for --set
//! "capsule.boussinesq" = [0.0, 10.0]
//! # A list of inline tables is one axis whose entries set several keys together
//! # (the name on the left is only a label):
//! phase = [{ "suspension.volume_fraction" = 0.1, "suspension.packing" = "random" },
//!          { "suspension.volume_fraction" = 0.4, "suspension.packing" = "fcc" }]
//!
//! [set]                                 # applied to every point
//! "run.duration" = 20.0
//! ```
//!
//! Each point runs in `OUT/<name>`, the name built from its grid values in the order of the file
//! (`capillary=0.1_boussinesq=10`; the last key of each dotted name, the whole key where two
//! would be the same), the last grid key varying fastest. Every point is checked by loading the
//! base configuration with its overrides before anything runs, so an unknown key, a wrong type
//! or an out-of-range value is reported with the key (and the point) before any work is done.
//!
//! Points run as child processes of the `capsflow` executable (`run BASE --out DIR --set …`,
//! `--jobs` at a time, their messages in `DIR/sweep.log`), each in its own process group: a point that is killed is simply an
//! interrupted run. On a rerun, a point with a complete `summary.json` is skipped, one with
//! checkpoints and no summary is continued with `capsflow resume`, one whose fit is missing is
//! refitted, and the rest start afresh. Without `run.checkpoint_every` in the configuration the
//! sweep sets one ([`DEFAULT_CHECKPOINT_T_STAR`] t*, or a twentieth of `run.steps`) so that an
//! interrupted point loses little. SIGINT/SIGTERM to the sweep stop launching points and pass
//! one SIGTERM to each running child, which checkpoints and stops. `OUT/sweep.lock` keeps a
//! second sweep from running into the same folder at the same time.

use crate::io::checkpoint;
use crate::sim::driver::checkpoint_dir;
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Checkpoint interval set on points whose configuration has none, in t*.
pub const DEFAULT_CHECKPOINT_T_STAR: f64 = 1.0;

/// One `key = value` configuration override.
pub type Assignment = (String, toml::Value);

/// One axis of the grid: a label and its entries, each a set of assignments (one for a plain
/// dotted key, several for a list of inline tables).
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    pub label: String,
    pub entries: Vec<Vec<Assignment>>,
}

/// A parsed sweep file.
#[derive(Debug, Clone)]
pub struct SweepFile {
    /// The sweep file itself.
    pub path: PathBuf,
    /// The base configuration, resolved against the sweep file's folder.
    pub base: PathBuf,
    /// The grid axes in the order of the file.
    pub axes: Vec<Axis>,
    /// `[set]`: applied to every point, before the grid values.
    pub set: Vec<Assignment>,
}

/// One point of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// Its run folder's name.
    pub name: String,
    /// Its grid values.
    pub grid: Vec<Assignment>,
    /// Every `--set` of its run: `[set]`, then the grid values (then, after [`plan`], the
    /// default checkpoint interval where the configuration has none).
    pub overrides: Vec<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSweep {
    base: String,
    #[serde(default)]
    grid: BTreeMap<String, toml::Spanned<toml::Value>>,
    #[serde(default)]
    set: BTreeMap<String, toml::Spanned<toml::Value>>,
}

/// Line number (1-based) of a byte offset.
fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// Flattens a value that is a (non-inline) table of tables into dotted keys.
fn flatten(prefix: &str, v: toml::Value, out: &mut Vec<Assignment>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                flatten(&format!("{prefix}.{k}"), v, out);
            }
        }
        v => out.push((prefix.to_string(), v)),
    }
}

/// Spanned entries of a `[grid]`/`[set]` table, flattened and in the order of the file.
fn ordered(
    text: &str,
    map: BTreeMap<String, toml::Spanned<toml::Value>>,
) -> Vec<(String, toml::Value, usize)> {
    let mut entries: Vec<(usize, String, toml::Value)> = map
        .into_iter()
        .map(|(k, v)| (v.span().start, k, v.into_inner()))
        .collect();
    entries.sort_by_key(|e| e.0);
    let mut out = Vec::new();
    for (start, k, v) in entries {
        let mut flat = Vec::new();
        flatten(&k, v, &mut flat);
        out.extend(flat.into_iter().map(|(k, v)| (k, v, line_of(text, start))));
    }
    out
}

fn check_key(file: &str, section: &str, key: &str, line: usize) -> Result<()> {
    if key.is_empty() || key.split('.').any(|p| p.trim().is_empty()) {
        bail!(
            "{file}: [{section}] key `{key}` (line {line}): expected a dotted configuration key such as \
             \"capsule.capillary\""
        );
    }
    Ok(())
}

impl SweepFile {
    /// Reads and checks a sweep file (the configurations are checked by [`plan`]).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read sweep file {}", path.display()))?;
        Self::parse(&text, path)
    }

    /// Parses sweep-file text; `path` names it in messages and anchors a relative `base`.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let file = path.display().to_string();
        let raw: RawSweep = toml::from_str(text).map_err(|e| {
            let msg = e.to_string();
            anyhow::anyhow!(
                "sweep file {file}: {} (allowed: base = \"config.toml\", [grid], [set])",
                msg.trim_end()
            )
        })?;
        let base = PathBuf::from(&raw.base);
        let base = if base.is_absolute() {
            base
        } else {
            path.parent().unwrap_or(Path::new("")).join(base)
        };
        let mut axes = Vec::new();
        for (key, value, line) in ordered(text, raw.grid) {
            check_key(&file, "grid", &key, line)?;
            let toml::Value::Array(list) = value else {
                bail!(
                    "{file}: [grid] key `{key}` (line {line}): expected a list of values, got {value}; \
                     a single value belongs in [set]"
                );
            };
            if list.is_empty() {
                bail!("{file}: [grid] key `{key}` (line {line}): the list of values is empty");
            }
            let linked = list.iter().all(|v| v.is_table());
            let entries: Vec<Vec<Assignment>> = if linked {
                let mut entries = Vec::new();
                for (i, v) in list.into_iter().enumerate() {
                    let mut flat = Vec::new();
                    if let toml::Value::Table(t) = v {
                        for (k, v) in t {
                            flatten(&k, v, &mut flat);
                        }
                    }
                    if flat.is_empty() {
                        bail!("{file}: [grid] key `{key}` (line {line}): entry {i} sets no keys");
                    }
                    for (k, _) in &flat {
                        check_key(&file, "grid", k, line)?;
                    }
                    entries.push(flat);
                }
                entries
            } else {
                if let Some(t) = list.iter().find(|v| v.is_table()) {
                    bail!(
                        "{file}: [grid] key `{key}` (line {line}): mixes tables ({t}) with plain values; \
                         give either values of `{key}` or tables of keys set together"
                    );
                }
                list.into_iter().map(|v| vec![(key.clone(), v)]).collect()
            };
            axes.push(Axis {
                label: key,
                entries,
            });
        }
        let mut set = Vec::new();
        for (key, value, line) in ordered(text, raw.set) {
            check_key(&file, "set", &key, line)?;
            set.push((key, value));
        }
        // A key may be given once.
        let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
        for (k, _) in &set {
            seen.insert(k, "[set]");
        }
        for a in &axes {
            let mut keys: Vec<&str> = a
                .entries
                .iter()
                .flatten()
                .map(|(k, _)| k.as_str())
                .collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                if let Some(other) = seen.insert(k, "[grid]") {
                    bail!("{file}: key `{k}` is given both in {other} and in [grid]; give it once");
                }
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            base,
            axes,
            set,
        })
    }

    /// The grid points (their cartesian product, last axis fastest), with names and the
    /// overrides of `[set]` and the grid; one point when there is no grid.
    pub fn points(&self) -> Result<Vec<Point>> {
        let labels = short_labels(&self.axes);
        let mut points = Vec::new();
        let total: usize = self.axes.iter().map(|a| a.entries.len()).product();
        for mut k in 0..total {
            let mut pick = vec![0; self.axes.len()];
            for (i, a) in self.axes.iter().enumerate().rev() {
                pick[i] = k % a.entries.len();
                k /= a.entries.len();
            }
            let grid: Vec<Assignment> = self
                .axes
                .iter()
                .zip(&pick)
                .flat_map(|(a, &p)| a.entries[p].iter().cloned())
                .collect();
            let name = if grid.is_empty() {
                "run".to_string()
            } else {
                grid.iter()
                    .map(|(key, v)| format!("{}={}", labels[key], value_label(v)))
                    .collect::<Vec<_>>()
                    .join("_")
            };
            let overrides = self
                .set
                .iter()
                .chain(&grid)
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            points.push(Point {
                name,
                grid,
                overrides,
            });
        }
        let mut names: Vec<&str> = points.iter().map(|p| p.name.as_str()).collect();
        names.sort();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            bail!(
                "{}: two grid points would share the run folder `{}`; make the values distinguishable",
                self.path.display(),
                w[0]
            );
        }
        Ok(points)
    }

    /// Every configuration key the grid sets, in order of first appearance (the summary's
    /// input columns).
    pub fn grid_keys(&self) -> Vec<String> {
        let mut keys: Vec<String> = Vec::new();
        for (k, _) in self.axes.iter().flat_map(|a| a.entries.iter().flatten()) {
            if !keys.contains(k) {
                keys.push(k.clone());
            }
        }
        keys
    }
}

/// The label of each grid key in folder names: its last segment, or the whole key where two
/// keys share the last segment.
fn short_labels(axes: &[Axis]) -> BTreeMap<String, String> {
    let keys: Vec<&String> = axes
        .iter()
        .flat_map(|a| a.entries.iter().flatten().map(|(k, _)| k))
        .collect();
    let last = |k: &str| k.rsplit('.').next().unwrap_or(k).to_string();
    keys.iter()
        .map(|k| {
            let short = last(k);
            let clash = keys.iter().any(|o| o != k && last(o) == short);
            ((*k).clone(), if clash { (*k).clone() } else { short })
        })
        .collect()
}

/// A value as it appears in a folder name or a CSV cell: whole floats without `.0`, strings
/// bare, arrays joined by `x`, anything outside `[A-Za-z0-9.+-]` replaced by `-`.
pub fn value_label(v: &toml::Value) -> String {
    let raw = match v {
        toml::Value::Float(f) if f.fract() == 0.0 && f.abs() < 1e15 => format!("{}", *f as i64),
        toml::Value::Float(f) => format!("{f}"),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::String(s) => s.clone(),
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Array(a) => a.iter().map(value_label).collect::<Vec<_>>().join("x"),
        other => other.to_string(),
    };
    raw.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '+' | '-') {
                c
            } else {
                '-'
            }
        })
        .collect()
}

/// What a point's folder holds, and so what the sweep does with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// `summary.json` with the fit: skipped.
    Done,
    /// `summary.json` without the fit (killed while fitting): `capsflow fit`.
    Unfitted,
    /// Checkpoints and no summary: `capsflow resume`.
    Interrupted,
    /// Nothing usable: `capsflow run`.
    Fresh,
}

/// The state of a run folder.
pub fn state_of(dir: &Path) -> State {
    let summary = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    match summary {
        Some(s) if s.get("D_bar").is_some() => State::Done,
        Some(s) if s.get("steps").is_some() => State::Unfitted,
        _ => match checkpoint::list(&checkpoint_dir(dir)) {
            Ok(list) if !list.is_empty() => State::Interrupted,
            _ => State::Fresh,
        },
    }
}

/// A point ready to run: where, in what state.
#[derive(Debug, Clone)]
pub struct Planned {
    pub point: Point,
    pub dir: PathBuf,
    pub state: State,
}

/// Loads the base configuration with every point's overrides (the configuration's own checks
/// name any bad key), adds the default checkpoint interval, and finds each folder's state. A
/// folder run earlier with another configuration is an error naming the differing keys.
pub fn plan(sweep: &SweepFile, out: &Path) -> Result<Vec<Planned>> {
    let mut planned = Vec::new();
    for mut point in sweep.points()? {
        let context = || {
            format!(
                "sweep file {}, point `{}` (base {})",
                sweep.path.display(),
                point.name,
                sweep.base.display()
            )
        };
        let loaded = crate::config::load(&sweep.base, &point.overrides)
            .map_err(anyhow::Error::from)
            .with_context(context)?;
        let c = &loaded.config;
        if c.capsule.is_none() {
            bail!(
                "{}: a sweep needs runs with capsules ([capsule] in the base configuration), whose summary.json it collects",
                context()
            );
        }
        let loaded = if c.run.checkpoint_every == 0.0 {
            let every = match c.run.steps {
                Some(steps) => (steps / 20).max(1).to_string(),
                None => format!("{DEFAULT_CHECKPOINT_T_STAR:?}"),
            };
            point
                .overrides
                .push(format!("run.checkpoint_every={every}"));
            crate::config::load(&sweep.base, &point.overrides)
                .map_err(anyhow::Error::from)
                .with_context(context)?
        } else {
            loaded
        };
        let dir = out.join(&point.name);
        let state = state_of(&dir);
        if state != State::Fresh {
            check_same_config(&dir, &loaded.table).with_context(context)?;
        }
        planned.push(Planned { point, dir, state });
    }
    Ok(planned)
}

/// Errors when `dir/config.resolved.toml` was written for another configuration.
fn check_same_config(dir: &Path, table: &toml::Table) -> Result<()> {
    let path = dir.join("config.resolved.toml");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(()); // a checkpoint holds its own configuration; resume checks it
    };
    let resolved: toml::Table = text
        .parse()
        .with_context(|| format!("parsing {}", path.display()))?;
    let empty = toml::Table::new();
    let before = resolved
        .get("input")
        .and_then(|v| v.as_table())
        .unwrap_or(&empty);
    let mut differ = Vec::new();
    diff_tables("", before, table, &mut differ);
    if !differ.is_empty() {
        bail!(
            "{} was run with another configuration (differing: {}); move the folder away to rerun it, \
             or restore the sweep file",
            dir.display(),
            differ.join(", ")
        );
    }
    Ok(())
}

fn diff_tables(prefix: &str, a: &toml::Table, b: &toml::Table, out: &mut Vec<String>) {
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    for k in keys {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match (a.get(k), b.get(k)) {
            (Some(toml::Value::Table(x)), Some(toml::Value::Table(y))) => {
                diff_tables(&key, x, y, out)
            }
            (x, y) if x == y => {}
            (x, y) => out.push(format!(
                "{key}: {} then, {} now",
                x.map_or("absent".into(), |v| v.to_string()),
                y.map_or("absent".into(), |v| v.to_string())
            )),
        }
    }
}

/// How the sweep runs its points.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// The `capsflow` executable the points run in.
    pub exe: PathBuf,
    /// Points at once.
    pub jobs: usize,
    /// Worker threads of each point.
    pub threads: usize,
    pub quiet: bool,
    /// Where the points' fluid runs (None: as their configurations say).
    pub device: Option<crate::config::Device>,
}

/// What a sweep did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SweepReport {
    pub points: usize,
    /// Already finished before this sweep.
    pub skipped: usize,
    /// Started afresh, resumed, or refitted, and finished.
    pub ran: usize,
    pub resumed: usize,
    /// Names of the points that failed.
    pub failed: Vec<String>,
    /// The signal that stopped the sweep, if any.
    pub signal: Option<i32>,
    /// Rows written to `summary.csv`.
    pub rows: usize,
}

struct Running {
    child: std::process::Child,
    index: usize,
    started: std::time::Instant,
    signalled: bool,
}

/// Runs a sweep into `out`: plans every point, runs those not finished (`opts.jobs` at once),
/// then writes `out/summary.csv` from every finished point.
pub fn run_sweep(file: &Path, out: &Path, opts: &SweepOptions) -> Result<SweepReport> {
    anyhow::ensure!(opts.jobs >= 1, "--jobs must be at least 1");
    anyhow::ensure!(opts.threads >= 1, "--threads must be at least 1");
    let sweep = SweepFile::load(file)?;
    let planned = plan(&sweep, out)?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output folder {}", out.display()))?;
    // A record of the sweep file next to its results (not onto itself, if run from there).
    let record = out.join("sweep.toml");
    let same = |a: &Path, b: &Path| matches!((a.canonicalize(), b.canonicalize()), (Ok(x), Ok(y)) if x == y);
    if !same(file, &record) {
        std::fs::copy(file, &record)
            .with_context(|| format!("copying {} into {}", file.display(), out.display()))?;
    }
    let _lock = lock_output(out)?;
    let signal = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_usize(sig, std::sync::Arc::clone(&signal), sig as usize)
            .context("installing signal handlers")?;
    }
    let mut report = SweepReport {
        points: planned.len(),
        ..Default::default()
    };
    let mut queue: std::collections::VecDeque<usize> = (0..planned.len())
        .filter(|&i| planned[i].state != State::Done)
        .collect();
    report.skipped = planned.len() - queue.len();
    let say = |msg: String| {
        if !opts.quiet {
            eprintln!("{msg}");
        }
    };
    say(format!(
        "sweep {}: {} points, {} finished already, {} to run ({} at once, {} threads each)",
        file.display(),
        planned.len(),
        report.skipped,
        queue.len(),
        opts.jobs,
        opts.threads
    ));
    let mut running: Vec<Running> = Vec::new();
    let mut launched = 0usize;
    let todo = queue.len();
    loop {
        let sig = signal.load(std::sync::atomic::Ordering::Relaxed);
        if sig != 0 && report.signal.is_none() {
            report.signal = Some(sig as i32);
            say(format!(
                "sweep: signal {sig}: stopping the running points at their next step (each writes a checkpoint)"
            ));
        }
        if report.signal.is_some() {
            queue.clear();
            for r in running.iter_mut().filter(|r| !r.signalled) {
                // One SIGTERM: the child finishes its step, checkpoints and exits.
                let _ = std::process::Command::new("kill")
                    .args(["-TERM", &r.child.id().to_string()])
                    .status();
                r.signalled = true;
            }
        }
        while running.len() < opts.jobs {
            let Some(i) = queue.pop_front() else { break };
            launched += 1;
            let p = &planned[i];
            say(format!(
                "[{launched}/{todo}] {}: {}",
                p.point.name,
                match p.state {
                    State::Fresh => "run",
                    State::Interrupted => "resume from its checkpoint",
                    State::Unfitted => "fit",
                    State::Done => "skip",
                }
            ));
            let child = spawn(&sweep, p, opts)?;
            if p.state == State::Interrupted {
                report.resumed += 1;
            }
            running.push(Running {
                child,
                index: i,
                started: std::time::Instant::now(),
                signalled: false,
            });
        }
        if running.is_empty() {
            break;
        }
        let mut k = 0;
        while k < running.len() {
            match running[k].child.try_wait() {
                Ok(Some(status)) => {
                    let r = running.swap_remove(k);
                    let p = &planned[r.index];
                    let secs = r.started.elapsed().as_secs_f64();
                    if status.success() && state_of(&p.dir) == State::Done {
                        report.ran += 1;
                        say(format!("{}: finished in {secs:.1} s", p.point.name));
                    } else if r.signalled {
                        say(format!(
                            "{}: stopped after {secs:.1} s; rerun the sweep to continue it",
                            p.point.name
                        ));
                    } else {
                        report.failed.push(p.point.name.clone());
                        eprintln!(
                            "{}: FAILED ({status}) after {secs:.1} s; the end of {}:\n{}",
                            p.point.name,
                            p.dir.join(LOG).display(),
                            log_tail(&p.dir.join(LOG), 8)
                        );
                    }
                }
                Ok(None) => k += 1,
                Err(e) => bail!(
                    "waiting for point {}: {e}",
                    planned[running[k].index].point.name
                ),
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    report.rows = write_summary_csv(&sweep, &planned, &out.join("summary.csv"))?;
    say(format!(
        "sweep: {} of {} points finished ({} now, {} before); {} wrote {} rows",
        report.skipped + report.ran,
        report.points,
        report.ran,
        report.skipped,
        out.join("summary.csv").display(),
        report.rows
    ));
    Ok(report)
}

/// `OUT/sweep.lock` while a sweep runs into OUT (holding its process id), removed when it ends.
pub struct OutputLock(PathBuf);

impl Drop for OutputLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Takes `out/sweep.lock`: two sweeps into one folder would run the same points at once. A
/// lock whose process is gone (a killed sweep) is taken over; where `/proc` does not exist the
/// owner cannot be checked and the lock is taken over too.
pub fn lock_output(out: &Path) -> Result<OutputLock> {
    let path = out.join("sweep.lock");
    for _ in 0..2 {
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
        {
            Ok(mut f) => {
                use std::io::Write;
                writeln!(f, "{}", std::process::id())
                    .with_context(|| format!("writing {}", path.display()))?;
                return Ok(OutputLock(path));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                let owner = std::fs::read_to_string(&path)
                    .ok()
                    .and_then(|t| t.trim().parse::<u32>().ok());
                if let Some(pid) = owner {
                    if Path::new(&format!("/proc/{pid}")).exists() {
                        bail!(
                            "another sweep (process {pid}) is running into {}; wait for it to end or stop it \
                             (its lock is {})",
                            out.display(),
                            path.display()
                        );
                    }
                }
                std::fs::remove_file(&path)
                    .with_context(|| format!("removing the stale lock {}", path.display()))?;
            }
            Err(e) => return Err(e).with_context(|| format!("creating {}", path.display())),
        }
    }
    bail!("cannot take the lock {}", path.display())
}

/// Each point's log of its child's output (appended to on every launch).
pub const LOG: &str = "sweep.log";

fn spawn(sweep: &SweepFile, p: &Planned, opts: &SweepOptions) -> Result<std::process::Child> {
    use std::os::unix::process::CommandExt;
    std::fs::create_dir_all(&p.dir)
        .with_context(|| format!("creating run folder {}", p.dir.display()))?;
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(p.dir.join(LOG))
        .with_context(|| format!("opening {}", p.dir.join(LOG).display()))?;
    let mut cmd = std::process::Command::new(&opts.exe);
    let threads = opts.threads.to_string();
    match p.state {
        State::Fresh => {
            cmd.arg("run").arg(&sweep.base).arg("--out").arg(&p.dir);
            for o in &p.point.overrides {
                cmd.arg("--set").arg(o);
            }
            cmd.args(["--threads", &threads]);
            if let Some(d) = opts.device {
                cmd.args(["--device", d.name()]);
            }
        }
        State::Interrupted => {
            cmd.arg("resume").arg(&p.dir).args(["--threads", &threads]);
            if let Some(d) = opts.device {
                cmd.args(["--device", d.name()]);
            }
        }
        State::Unfitted | State::Done => {
            cmd.arg("fit").arg(&p.dir);
        }
    }
    // Not --quiet: the log gets the run's messages (no progress bar, it is not a terminal).
    cmd.stdout(log.try_clone()?)
        .stderr(log)
        .stdin(std::process::Stdio::null())
        // Its own process group: a Ctrl-C reaches the sweep, which passes on one SIGTERM.
        .process_group(0);
    cmd.spawn()
        .with_context(|| format!("starting {} for point {}", opts.exe.display(), p.point.name))
}

fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// The columns of `summary.csv` after `run` and the grid keys.
pub const SUMMARY_COLUMNS: [&str; 36] = [
    "Ca",
    "Bq",
    "phi",
    "N",
    "Re",
    "R",
    "D_bar",
    "D_bar_err",
    "theta",
    "theta_err",
    "t_L",
    "t_L_err",
    "omega",
    "omega_err",
    "r1",
    "r1_err",
    "r2",
    "r2_err",
    "r3",
    "r3_err",
    "D",
    "D_err",
    "mu_r",
    "mu_r_err",
    "mu_r_wall",
    "mu_r_wall_err",
    "mu_r_contact",
    "mu_r_contact_err",
    "Ca_eff",
    "sigma_v_over_sigma_p",
    "converged",
    "fits_converged",
    "steps",
    "t_star_steps",
    "wall_clock_s",
    "fit_residual_rms",
];

/// The summary values of one finished run folder, in [`SUMMARY_COLUMNS`] order (NaN where
/// `summary.json` lacks one).
///
/// ⟨D̄⟩, ⟨t_L⟩, ⟨ω⟩: the capsule average of the per-capsule fits that converged (mean ±
/// std/√n, n = `fits_converged` of the N capsules) when N > 1, else the fit of the single
/// capsule; `converged` is that of the fit of the capsule-averaged D(t); θ and r_i: the
/// steady values (mean over the last fifth) averaged over capsules. Ca_eff, when the summary has none, is Ca·μ_r.
pub fn summary_values(s: &serde_json::Value) -> Vec<f64> {
    let num = |v: Option<&serde_json::Value>| {
        v.and_then(|v| v.as_f64().or_else(|| v.as_bool().map(|b| b as u8 as f64)))
            .unwrap_or(f64::NAN)
    };
    let get = |path: &[&str]| {
        let mut v = Some(s);
        for p in path {
            v = v.and_then(|x| x.get(p));
        }
        num(v)
    };
    let n = get(&["inputs", "N"]);
    let fitted = |key: &str| -> (f64, f64) {
        if n > 1.0 {
            (
                get(&["per_capsule", key, "mean"]),
                get(&["per_capsule", key, "err"]),
            )
        } else {
            (get(&[key]), get(&[&format!("{key}_err")]))
        }
    };
    let (d_bar, d_bar_err) = fitted("D_bar");
    let (t_l, t_l_err) = fitted("t_L");
    let (omega, omega_err) = fitted("omega");
    let ca = get(&["inputs", "Ca"]);
    let mu_r = get(&["mu_r"]);
    let ca_eff = match get(&["Ca_eff"]) {
        v if v.is_finite() => v,
        _ => ca * mu_r,
    };
    vec![
        ca,
        get(&["inputs", "Bq"]),
        get(&["inputs", "phi"]),
        n,
        get(&["inputs", "Re"]),
        get(&["inputs", "R"]),
        d_bar,
        d_bar_err,
        get(&["theta", "mean"]),
        get(&["theta", "err"]),
        t_l,
        t_l_err,
        omega,
        omega_err,
        get(&["r1", "mean"]),
        get(&["r1", "err"]),
        get(&["r2", "mean"]),
        get(&["r2", "err"]),
        get(&["r3", "mean"]),
        get(&["r3", "err"]),
        get(&["D", "mean"]),
        get(&["D", "err"]),
        mu_r,
        get(&["mu_r_err"]),
        get(&["mu_r_wall"]),
        get(&["mu_r_wall_err"]),
        get(&["mu_r_contact"]),
        get(&["mu_r_contact_err"]),
        ca_eff,
        get(&["sigma_v_over_sigma_p"]),
        get(&["converged"]),
        get(&["per_capsule", "converged"]),
        get(&["steps"]),
        get(&["t_star_steps"]),
        get(&["wall_clock_s"]),
        get(&["residual_rms"]),
    ]
}

/// The provenance columns of `summary.csv`, after [`SUMMARY_COLUMNS`]: text cells taken from
/// each run's `summary.json` (`provenance`), empty where a run has none.
pub const PROVENANCE_COLUMNS: [&str; 7] = [
    "capsflow_version",
    "git_commit",
    "date",
    "host",
    "threads",
    "ranks",
    "command_line",
];

/// The provenance cells of one run, in [`PROVENANCE_COLUMNS`] order: the command line joined
/// by spaces; every cell quoted as RFC 4180 says when it holds a comma, a quote or a line
/// break.
pub fn provenance_cells(s: &serde_json::Value) -> Vec<String> {
    let p = s.get("provenance");
    PROVENANCE_COLUMNS
        .iter()
        .map(|k| {
            let text = match p.and_then(|p| p.get(*k)) {
                Some(serde_json::Value::String(v)) => v.clone(),
                Some(serde_json::Value::Array(args)) => args
                    .iter()
                    .map(|a| a.as_str().map_or_else(|| a.to_string(), str::to_string))
                    .collect::<Vec<_>>()
                    .join(" "),
                Some(serde_json::Value::Null) | None => String::new(),
                Some(v) => v.to_string(),
            };
            crate::io::csv::quoted(&text)
        })
        .collect()
}

/// A number as a CSV cell: integers bare, others shortest round-trip (`NaN` where missing).
pub fn csv_number(v: f64) -> String {
    if v.is_finite() && v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else if v.is_finite() && (v.abs() < 1e-4 || v.abs() >= 1e15) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Writes `summary.csv`: `run`, the grid keys, then [`SUMMARY_COLUMNS`] and
/// [`PROVENANCE_COLUMNS`], one row per finished point in grid order; returns the number of rows.
pub fn write_summary_csv(sweep: &SweepFile, planned: &[Planned], path: &Path) -> Result<usize> {
    let keys = sweep.grid_keys();
    let mut text = String::from("run");
    let columns = SUMMARY_COLUMNS.into_iter().chain(PROVENANCE_COLUMNS);
    for k in keys.iter().map(String::as_str).chain(columns) {
        text.push(',');
        text.push_str(k);
    }
    text.push('\n');
    let mut rows = 0;
    for p in planned {
        let spath = p.dir.join("summary.json");
        let Ok(s) = std::fs::read_to_string(&spath) else {
            continue;
        };
        let s: serde_json::Value =
            serde_json::from_str(&s).with_context(|| format!("parsing {}", spath.display()))?;
        if s.get("D_bar").is_none() {
            continue;
        }
        text.push_str(&p.point.name);
        for k in &keys {
            let v = p.point.grid.iter().find(|(g, _)| g == k).map(|(_, v)| v);
            let _ = write!(text, ",{}", v.map(value_label).unwrap_or_default());
        }
        for v in summary_values(&s) {
            let _ = write!(text, ",{}", csv_number(v));
        }
        for c in provenance_cells(&s) {
            let _ = write!(text, ",{c}");
        }
        text.push('\n');
        rows += 1;
    }
    let tmp = path.with_extension("csv.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SweepFile> {
        SweepFile::parse(text, Path::new("/sweeps/s.toml"))
    }

    #[test]
    fn grid_is_the_cartesian_product_in_file_order() {
        let s = parse(
            "base = \"../cfg/base.toml\"\n[grid]\n\"capsule.capillary\" = [0.1, 0.25]\n\
             \"capsule.boussinesq\" = [0.0, 10.0, 50.0]\n[set]\n\"run.duration\" = 3.0\n\
             \"domain.size\" = [16, 16, 16]\n",
        )
        .unwrap();
        assert_eq!(s.base, PathBuf::from("/sweeps/../cfg/base.toml"));
        let pts = s.points().unwrap();
        let names: Vec<&str> = pts.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "capillary=0.1_boussinesq=0",
                "capillary=0.1_boussinesq=10",
                "capillary=0.1_boussinesq=50",
                "capillary=0.25_boussinesq=0",
                "capillary=0.25_boussinesq=10",
                "capillary=0.25_boussinesq=50",
            ]
        );
        assert_eq!(
            pts[5].overrides,
            [
                "run.duration=3.0",
                "domain.size=[16, 16, 16]",
                "capsule.capillary=0.25",
                "capsule.boussinesq=50.0"
            ]
        );
        assert_eq!(s.grid_keys(), ["capsule.capillary", "capsule.boussinesq"]);
        // An absolute base stays; no grid is one point.
        let s = parse("base = \"/abs/b.toml\"\n").unwrap();
        assert_eq!(s.base, PathBuf::from("/abs/b.toml"));
        assert_eq!(s.points().unwrap().len(), 1);
    }

    #[test]
    fn linked_axes_nested_keys_and_names() {
        let s = parse(
            "base = \"b.toml\"\n[grid]\nphase = [{ \"suspension.volume_fraction\" = 0.001, \"suspension.packing\" = \"random\" },\n\
             { \"suspension.volume_fraction\" = 0.4, \"suspension.packing\" = \"fcc\" }]\n\
             capsule.capillary = [1e-5, 2]\n\"flow.x\" = [\"a b\"]\n\"other.x\" = [true]\n",
        )
        .unwrap();
        let pts = s.points().unwrap();
        assert_eq!(pts.len(), 4);
        assert_eq!(
            pts[0].name,
            "packing=random_volume_fraction=0.001_capillary=0.00001_flow.x=a-b_other.x=true"
        );
        assert_eq!(
            pts[3].overrides,
            [
                "suspension.packing=\"fcc\"",
                "suspension.volume_fraction=0.4",
                "capsule.capillary=2",
                "flow.x=\"a b\"",
                "other.x=true"
            ]
        );
    }

    #[test]
    fn bad_sweep_files_name_the_key() {
        let cases: &[(&str, &[&str])] = &[
            ("[grid]\n\"capsule.capillary\" = [0.1]\n", &["base"]),
            (
                "base = \"b.toml\"\ncolour = 3\n",
                &["colour", "base = \"config.toml\", [grid], [set]"],
            ),
            (
                "base = \"b.toml\"\n[grid]\n\"capsule.capillary\" = []\n",
                &["capsule.capillary", "line 3", "empty"],
            ),
            (
                "base = \"b.toml\"\n[grid]\n\"capsule.capillary\" = 0.1\n",
                &["capsule.capillary", "list", "[set]"],
            ),
            (
                "base = \"b.toml\"\n[grid]\n\"capsule.capillary\" = [0.1]\n[set]\n\"capsule.capillary\" = 0.2\n",
                &["capsule.capillary", "both"],
            ),
            (
                "base = \"b.toml\"\n[grid]\n\"capsule..capillary\" = [0.1]\n",
                &["capsule..capillary", "dotted"],
            ),
            (
                "base = \"b.toml\"\n[grid]\nx = [{ \"a.b\" = 1 }, 2]\n",
                &["`x`", "mixes"],
            ),
            (
                "base = \"b.toml\"\n[grid]\n\"a.b\" = [1, 1.0]\n",
                &["share the run folder", "b=1"],
            ),
        ];
        for (text, needles) in cases {
            let e = parse(text)
                .and_then(|s| s.points())
                .expect_err(text)
                .to_string();
            for n in *needles {
                assert!(e.contains(n), "{text:?}: `{e}` lacks `{n}`");
            }
        }
    }

    #[test]
    fn unknown_or_bad_config_keys_are_reported_before_running() {
        let dir = std::env::temp_dir().join(format!("capsflow-sweep-plan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("b.toml"),
            "[domain]\nsize = [16, 16, 16]\n[flow]\nreynolds = 0.05\n[capsule]\nradius = 3.0\nmesh = 4\n\
             capillary = 0.2\n[run]\nduration = 1.0\noutput_every = 0.1\n",
        )
        .unwrap();
        let sweep = |grid: &str| {
            SweepFile::parse(
                &format!("base = \"b.toml\"\n[grid]\n{grid}\n"),
                &dir.join("s.toml"),
            )
            .unwrap()
        };
        let e = format!(
            "{:#}",
            plan(&sweep("\"capsule.capilary\" = [0.1]"), &dir.join("out")).unwrap_err()
        );
        assert!(
            e.contains("capsule.capilary")
                && e.contains("unknown field")
                && e.contains("capilary=0.1"),
            "{e}"
        );
        let e = format!(
            "{:#}",
            plan(
                &sweep("\"capsule.capillary\" = [0.1, -1.0]"),
                &dir.join("out")
            )
            .unwrap_err()
        );
        assert!(
            e.contains("capsule.capillary")
                && e.contains("must be > 0")
                && e.contains("capillary=-1"),
            "{e}"
        );
        // A good grid: the default checkpoint interval is added, every folder is fresh.
        let p = plan(
            &sweep("\"capsule.capillary\" = [0.1, 0.2]"),
            &dir.join("out"),
        )
        .unwrap();
        assert_eq!(p.len(), 2);
        assert!(p.iter().all(|p| p.state == State::Fresh));
        assert_eq!(
            p[1].point.overrides,
            ["capsule.capillary=0.2", "run.checkpoint_every=1.0"]
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn one_sweep_at_a_time_per_output_folder() {
        let dir = std::env::temp_dir().join(format!("capsflow-sweep-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let lock = lock_output(&dir).unwrap();
        let e = lock_output(&dir).err().expect("a second lock").to_string();
        assert!(
            e.contains("another sweep") && e.contains(&std::process::id().to_string()),
            "{e}"
        );
        drop(lock);
        assert!(!dir.join("sweep.lock").exists());
        // A lock left by a process that is gone is taken over.
        std::fs::write(dir.join("sweep.lock"), "4294967295\n").unwrap();
        drop(lock_output(&dir).unwrap());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn summary_values_pick_per_capsule_fits_for_suspensions() {
        let mut s = serde_json::json!({
            "inputs": {"Ca": 0.2, "Bq": 10.0, "phi": 0.1, "N": 1, "Re": 0.05, "R": 3.0},
            "D_bar": 0.2, "D_bar_err": 0.01, "t_L": 1.5, "t_L_err": 0.1, "omega": 0.3, "omega_err": 0.02,
            "theta": {"mean": 0.5, "err": 0.0}, "r1": {"mean": 1.2, "err": 0.0},
            "per_capsule": {"D_bar": {"mean": 0.25, "err": 0.03}, "t_L": {"mean": 1.7, "err": 0.2},
                            "omega": {"mean": 0.1, "err": 0.05}, "N": 12, "converged": 9},
            "mu_r": 1.3, "converged": true, "steps": 100,
        });
        let col =
            |v: &[f64], name: &str| v[SUMMARY_COLUMNS.iter().position(|c| *c == name).unwrap()];
        let v = summary_values(&s);
        assert_eq!((col(&v, "D_bar"), col(&v, "D_bar_err")), (0.2, 0.01));
        assert_eq!(col(&v, "t_L"), 1.5);
        assert_eq!(col(&v, "converged"), 1.0);
        assert!((col(&v, "Ca_eff") - 0.26).abs() < 1e-12);
        assert!(col(&v, "mu_r_wall").is_nan() && col(&v, "r2").is_nan());
        s["inputs"]["N"] = 12.into();
        s["Ca_eff"] = 0.3.into();
        let v = summary_values(&s);
        assert_eq!((col(&v, "D_bar"), col(&v, "D_bar_err")), (0.25, 0.03));
        assert_eq!((col(&v, "omega"), col(&v, "omega_err")), (0.1, 0.05));
        assert_eq!(col(&v, "Ca_eff"), 0.3);
        assert_eq!(col(&v, "fits_converged"), 9.0);
        assert_eq!(csv_number(f64::NAN), "NaN");
        assert_eq!(csv_number(3.0), "3");
        assert_eq!(csv_number(0.25), "0.25");
        assert_eq!(csv_number(1.5e-7).parse::<f64>().unwrap(), 1.5e-7);
    }
}
