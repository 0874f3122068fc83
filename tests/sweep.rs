//! End-to-end tests of `capsflow sweep`, `plot` and `render` (issue 6): a tiny real sweep
//! through the binary (summary rows match the runs, finished points are skipped, an
//! interrupted point is resumed to the same result as an uninterrupted run), every figure from
//! a synthetic sweep, and the membrane picture of a run.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_capsflow"))
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("capsflow-sweep-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(out: std::process::Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "failed: {err}");
    err
}

/// 16³, R = 3, 320 faces, Re = 0.05: a few hundred steps per point.
const TINY: &str = "[domain]\nsize = [16, 16, 16]\n\n[flow]\nreynolds = 0.05\n\n[capsule]\nradius = 3.0\nmesh = 4\n\
                    capillary = 0.2\n\n[run]\nduration = 2.0\noutput_every = 0.05\nvtk_every = 1.0\n";

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// summary.csv as (header, rows of cells).
fn csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines.map(capsflow::io::csv::split_line).collect();
    (header, rows)
}

/// A scratch folder with `tiny.toml` and the sweep file `s.toml` (base = tiny.toml).
fn sweep_setup(name: &str, sweep: &str) -> PathBuf {
    let dir = tmpdir(name);
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    std::fs::write(dir.join("s.toml"), format!("base = \"tiny.toml\"\n{sweep}")).unwrap();
    dir
}

/// `capsflow run tiny.toml --out FOLDER --set …` on one thread, plus `extra` arguments.
fn run_tiny(dir: &Path, folder: &Path, sets: &[&str], extra: &[&str]) {
    let mut cmd = bin();
    cmd.arg("run")
        .arg(dir.join("tiny.toml"))
        .arg("--out")
        .arg(folder)
        .args(["--quiet", "--threads", "1"]);
    for s in sets {
        cmd.args(["--set", s]);
    }
    ok(cmd.args(extra).output().unwrap());
}

#[test]
fn sweep_runs_skips_finished_points_and_resumes_interrupted_ones() {
    let dir = sweep_setup(
        "e2e",
        "[grid]\n\"capsule.capillary\" = [0.2, 0.3]\n[set]\n\"capsule.boussinesq\" = 1.0\n",
    );
    let out = dir.join("out");
    let point = out.join("capillary=0.2");
    // The same point uninterrupted, for comparison, and interrupted at step 200 of 432 (as a
    // killed run leaves it: a checkpoint, rows up to there, no summary).
    let sets = [
        "capsule.boussinesq=1.0",
        "capsule.capillary=0.2",
        "run.checkpoint_every=1.0",
    ];
    run_tiny(&dir, &dir.join("reference"), &sets, &[]);
    run_tiny(&dir, &point, &sets, &["--stop-at-step", "200"]);
    assert!(!point.join("summary.json").exists());
    let rows_before = std::fs::read_to_string(point.join("capsules.csv"))
        .unwrap()
        .lines()
        .count();

    let sweep = || {
        bin()
            .arg("sweep")
            .arg(dir.join("s.toml"))
            .arg("--out")
            .arg(&out)
            .args(["--jobs", "2", "--threads", "1"])
            .output()
            .unwrap()
    };
    let log = ok(sweep());
    assert!(
        log.contains("capillary=0.2: resume") && log.contains("capillary=0.3: run"),
        "{log}"
    );
    // Resumed, not restarted: the sweep log of the point says so, and its capsules.csv is the
    // uninterrupted run's, each output time exactly once.
    let point_log = std::fs::read_to_string(point.join("sweep.log")).unwrap();
    assert!(point_log.contains("resuming from"), "{point_log}");
    let resumed = std::fs::read_to_string(point.join("capsules.csv")).unwrap();
    let reference = std::fs::read_to_string(dir.join("reference/capsules.csv")).unwrap();
    assert!(rows_before > 10 && rows_before < resumed.lines().count());
    assert_eq!(
        resumed, reference,
        "resumed point differs from an uninterrupted run"
    );
    let times: Vec<&str> = resumed
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    let mut unique = times.clone();
    unique.dedup();
    assert_eq!(unique.len(), times.len(), "an output time repeats");
    assert_eq!(
        json(&point.join("summary.json"))["D_bar"],
        json(&dir.join("reference/summary.json"))["D_bar"]
    );

    // summary.csv: a row per point, matching its summary.json.
    let (header, rows) = csv(&out.join("summary.csv"));
    assert_eq!(rows.len(), 2);
    let cell = |row: &[String], name: &str| -> f64 {
        let k = header.iter().position(|h| h == name).unwrap();
        row[k].parse().unwrap()
    };
    for (row, name, ca) in [
        (&rows[0], "capillary=0.2", 0.2),
        (&rows[1], "capillary=0.3", 0.3),
    ] {
        assert_eq!(row[0], name);
        let s = json(&out.join(name).join("summary.json"));
        assert_eq!(cell(row, "capsule.capillary"), ca);
        assert_eq!(cell(row, "Ca"), ca);
        assert_eq!(cell(row, "Bq"), 1.0);
        for (col, v) in [
            ("D_bar", &s["D_bar"]),
            ("D_bar_err", &s["D_bar_err"]),
            ("t_L", &s["t_L"]),
            ("omega_err", &s["omega_err"]),
            ("theta", &s["theta"]["mean"]),
            ("r1", &s["r1"]["mean"]),
            ("r3", &s["r3"]["mean"]),
            ("phi", &s["inputs"]["phi"]),
            ("steps", &s["steps"]),
            ("wall_clock_s", &s["wall_clock_s"]),
            ("mu_r", &s["mu_r"]),
            ("mu_r_wall", &s["mu_r_wall"]),
            ("Ca_eff", &s["Ca_eff"]),
        ] {
            assert_eq!(cell(row, col), v.as_f64().unwrap(), "{name}: {col}");
        }
        assert!(cell(row, "mu_r") > 1.0, "a capsule raises the viscosity");
        // The provenance of the run, as its summary.json records it.
        let text = |name: &str| row[header.iter().position(|h| h == name).unwrap()].clone();
        let p = &s["provenance"];
        assert_eq!(
            text("capsflow_version"),
            p["capsflow_version"].as_str().unwrap()
        );
        assert_eq!(text("git_commit"), p["git_commit"].as_str().unwrap());
        assert_eq!(text("date"), p["date"].as_str().unwrap());
        assert_eq!(text("threads"), p["threads"].to_string());
        assert_eq!(text("ranks"), "1");
        assert!(
            text("command_line").contains("sweep"),
            "{}",
            text("command_line")
        );
        assert_eq!(
            row.len(),
            header.len(),
            "{name}: a cell too many or too few"
        );
    }

    // A rerun skips both points: nothing is rewritten.
    let mtimes: Vec<_> = ["capillary=0.2", "capillary=0.3"]
        .iter()
        .map(|n| {
            std::fs::metadata(out.join(n).join("summary.json"))
                .unwrap()
                .modified()
                .unwrap()
        })
        .collect();
    let log = ok(sweep());
    assert!(log.contains("2 finished already, 0 to run"), "{log}");
    for (n, t) in ["capillary=0.2", "capillary=0.3"].iter().zip(&mtimes) {
        let now = std::fs::metadata(out.join(n).join("summary.json"))
            .unwrap()
            .modified()
            .unwrap();
        assert_eq!(now, *t, "{n} was rerun");
    }
    assert_eq!(csv(&out.join("summary.csv")).1.len(), 2);

    // A changed [set] is caught before anything runs.
    std::fs::write(
        dir.join("s.toml"),
        "base = \"tiny.toml\"\n[grid]\n\"capsule.capillary\" = [0.2, 0.3]\n[set]\n\"capsule.boussinesq\" = 2.0\n",
    )
    .unwrap();
    let o = sweep();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && err.contains("another configuration")
            && err.contains("capsule.boussinesq"),
        "{err}"
    );

    // The membranes of the newest snapshot as a picture.
    let png = dir.join("m.png");
    ok(bin()
        .arg("render")
        .arg(&point)
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap());
    let (w, h, _) = decode_png(&png);
    assert!(w > 600 && h > 600, "{w} x {h}");
    let o = bin()
        .arg("render")
        .arg(&point)
        .args(["--step", "7"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("step 7") && err.contains("0, 216, 432"),
        "{err}"
    );
    // Coloured by a face field, with a colour bar; a field the snapshot lacks is named with
    // the ones it has.
    let field = dir.join("e.png");
    ok(bin()
        .arg("render")
        .arg(&point)
        .args(["--color", "energy_density", "--out"])
        .arg(&field)
        .output()
        .unwrap());
    let (wf, _, pixels) = decode_png(&field);
    assert!(wf > w, "a colour bar widens the picture: {wf} vs {w}");
    // viridis' dark end (68, 1, 84) and bright end (253, 231, 37) are both there (the bar).
    let near = |p: &[u8], c: [u8; 3]| (0..3).all(|k| (p[k] as i32 - c[k] as i32).abs() < 6);
    assert!(pixels.chunks_exact(3).any(|p| near(p, [68, 1, 84])));
    assert!(pixels.chunks_exact(3).any(|p| near(p, [253, 231, 37])));
    let o = bin()
        .arg("render")
        .arg(&point)
        .args(["--color", "bogus"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--color bogus") && err.contains("energy_density"),
        "{err}"
    );
    // Every snapshot as a frame of one size.
    let frames = dir.join("frames");
    ok(bin()
        .arg("render")
        .arg(&point)
        .args(["--all", "--height", "120", "--out"])
        .arg(&frames)
        .output()
        .unwrap());
    let mut names: Vec<String> = std::fs::read_dir(&frames)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let snapshots = std::fs::read_dir(point.join("vtk"))
        .unwrap()
        .filter(|e| {
            let n = e.as_ref().unwrap().file_name();
            n.to_string_lossy().starts_with("membranes_")
        })
        .count();
    assert_eq!(names.len(), snapshots, "{names:?}");
    let sizes: Vec<(u32, u32)> = names
        .iter()
        .map(|n| {
            let (w, h, _) = decode_png(&frames.join(n));
            (w, h)
        })
        .collect();
    assert!(sizes.windows(2).all(|p| p[0] == p[1]), "{sizes:?}");
    // --movie: without ffmpeg it says so (the frames stay); with one, it is called on the
    // frames' concat list and writes the movie.
    let fake = dir.join("fakebin");
    std::fs::create_dir_all(&fake).unwrap();
    let o = bin()
        .arg("render")
        .arg(&point)
        .args(["--movie", "--height", "120"])
        .env("PATH", &fake)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && err.contains("needs ffmpeg on PATH")
            && point.join("frames").is_dir(),
        "{err}"
    );
    let script = fake.join("ffmpeg");
    std::fs::write(
        &script,
        // (PATH holds only this folder: the script uses shell built-ins alone.)
        "#!/bin/sh\necho \"$@\" > \"${0%/*}/args\"\nfor last; do :; done\necho movie > \"$last\"\n",
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    let movie = dir.join("m.gif");
    ok(bin()
        .arg("render")
        .arg(&point)
        .args(["--height", "120", "--fps", "5", "--movie"])
        .arg(&movie)
        .env("PATH", &fake)
        .output()
        .unwrap());
    assert!(movie.is_file());
    let args = std::fs::read_to_string(fake.join("args")).unwrap();
    assert!(args.contains("concat") && args.contains("fps=5"), "{args}");
    let list = std::fs::read_to_string(point.join("frames/frames.txt")).unwrap();
    assert_eq!(list.matches("file '").count(), snapshots + 1, "{list}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_sweep_files_are_rejected_naming_the_key() {
    let dir = tmpdir("bad");
    std::fs::write(dir.join("tiny.toml"), TINY).unwrap();
    for (text, needles) in [
        (
            "base = \"tiny.toml\"\n[grid]\n\"capsule.capilary\" = [0.1, 0.2]\n",
            &["capsule.capilary", "unknown field"][..],
        ),
        (
            "base = \"tiny.toml\"\n[grid]\n\"capsule.capillary\" = []\n",
            &["capsule.capillary", "empty"][..],
        ),
        (
            "base = \"tiny.toml\"\n[grid]\n\"capsule.capillary\" = [0.1]\n[sett]\nx = 1\n",
            &["sett"][..],
        ),
        ("base = \"missing.toml\"\n", &["missing.toml"][..]),
    ] {
        std::fs::write(dir.join("s.toml"), text).unwrap();
        let o = bin()
            .arg("sweep")
            .arg(dir.join("s.toml"))
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{text}");
        for n in needles {
            assert!(err.contains(n), "{text:?}: `{err}` lacks `{n}`");
        }
        assert!(!dir.join("out").join("capilary=0.1").exists());
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A text element of an SVG written by plotters: its text, anchor point and size.
#[derive(Debug)]
struct SvgText {
    text: String,
    x: f64,
    y: f64,
    size: f64,
}

fn svg_attr(element: &str, name: &str) -> Option<f64> {
    let key = format!(" {name}=\"");
    let start = element.find(&key)? + key.len();
    let end = element[start..].find('"')? + start;
    element[start..end].parse().ok()
}

/// Every `<text>` element of `svg`, in order.
fn svg_texts(svg: &str) -> Vec<SvgText> {
    svg.split("<text")
        .skip(1)
        .filter_map(|el| {
            let (head, rest) = el.split_once('>')?;
            let text = rest.split("</text>").next()?.trim().to_string();
            Some(SvgText {
                text,
                x: svg_attr(head, "x")?,
                y: svg_attr(head, "y")?,
                size: svg_attr(head, "font-size")?,
            })
        })
        .collect()
}

/// The data frames (unfilled rectangles) of `svg`: x, y, width, height.
fn svg_frames(svg: &str) -> Vec<(f64, f64, f64, f64)> {
    svg.split("<rect")
        .skip(1)
        .filter_map(|el| {
            let head = el.split('>').next()?;
            if !head.contains("fill=\"none\"") {
                return None;
            }
            Some((
                svg_attr(head, "x")?,
                svg_attr(head, "y")?,
                svg_attr(head, "width")?,
                svg_attr(head, "height")?,
            ))
        })
        .collect()
}

fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// A synthetic sweep: Ca ∈ {0.1, 0.2, 1}, Bq ∈ {0, 50}, a single capsule and φ = 0.1, 0.4;
/// run folders with capsules.csv, fit.csv and suspension.csv for the single capsule at Ca = 0.2.
fn synthetic_sweep(dir: &Path) {
    let mut text = String::from(
        "run,Ca,Bq,phi,N,R,D_bar,D_bar_err,theta,theta_err,t_L,t_L_err,omega,omega_err,r1,r1_err,r2,r2_err,r3,r3_err,\
         mu_r,mu_r_err,Ca_eff,sigma_v_over_sigma_p\n",
    );
    for (phi, n) in [(0.00102, 1), (0.1, 98), (0.4, 391)] {
        for bq in [0.0, 50.0] {
            for ca in [0.1, 0.2, 1.0] {
                let name = format!("ca{ca}_bq{bq}_phi{phi}");
                let d = 0.3 * ca / (1.0 + 0.02 * bq) * (1.0 + phi);
                let mu_r = 1.0 + 2.5 * phi + 5.0 * phi * phi + 0.001 * bq;
                // One missing value (NaN) and one run without μ_r: skipped, not fatal.
                let sigma = if bq > 0.0 {
                    format!("{}", 0.9 - phi)
                } else {
                    "NaN".into()
                };
                let mu = if phi == 0.4 && ca == 0.1 && bq == 0.0 {
                    "NaN".to_string()
                } else {
                    mu_r.to_string()
                };
                text.push_str(&format!(
                    "{name},{ca},{bq},{phi},{n},8,{d},0.002,{},0.01,{},0.1,{},0.02,{},0.01,{},0.01,{},0.01,{mu},0.01,{},{sigma}\n",
                    0.7 - 0.3 * ca,
                    0.5 + 0.02 * bq,
                    0.1 + ca,
                    8.0 * (1.0 + d),
                    8.0 * (1.0 - 0.1 * d),
                    8.0 * (1.0 - d),
                    ca * mu_r,
                ));
                if n == 1 && ca == 0.2 {
                    let run = dir.join(&name);
                    std::fs::create_dir_all(&run).unwrap();
                    let mut caps = String::from("step,time,capsule,D,theta,extra_column\n");
                    let mut susp = String::from("step,time,mean_D,mean_theta,sxz_elastic,sxz_viscous,sxz_contact,sxz_particle,mu_r_stresslet,mu_r_wall,min_gap\n");
                    for k in 0..=200 {
                        let t = 0.05 * k as f64;
                        let dt = d * (1.0 - (-t / 0.5).exp() * (0.3 * t).cos());
                        caps.push_str(&format!("{k},{t},0,{dt},0.5,1\n"));
                        susp.push_str(&format!(
                            "{k},{t},{dt},0.5,{},{},0,{},1,1,NaN\n",
                            0.01 * t.min(2.0),
                            0.002 * bq * (1.0 - (-t).exp()),
                            0.01 * t.min(2.0) + 0.002 * bq * (1.0 - (-t).exp())
                        ));
                    }
                    std::fs::write(run.join("capsules.csv"), caps).unwrap();
                    std::fs::write(run.join("suspension.csv"), susp).unwrap();
                    std::fs::write(
                        run.join("fit.csv"),
                        format!("capsule,D_bar,D_bar_err,t_L,t_L_err,omega,omega_err,residual_rms,converged\n0,{d},0,0.5,0,0.3,0,0,1\n-1,{d},0,0.5,0,0.3,0,0,1\n"),
                    )
                    .unwrap();
                }
            }
        }
    }
    std::fs::write(dir.join("summary.csv"), text).unwrap();
}

#[test]
fn plot_writes_every_figure_with_its_series() {
    let dir = tmpdir("plot");
    synthetic_sweep(&dir);
    let written = capsflow::analysis::figures::plot_sweep(&dir, &dir.join("figures")).unwrap();
    // (figure, series with data): 2 Bq per panel; Fig. 2 markers + fit lines; Fig. 5 three
    // stresses × Bq 0 and 50; Fig. 8 (a) 2 Bq × 2 φ, (b) 2 Bq + Einstein + Batchelor; Fig. 12
    // Bq = 50 × 3 φ; per-φ figures 3 panels × 2 Bq; Fig. 14 × 3 radii.
    let expected = [
        ("fig02_deformation_vs_time", 4, 2),
        ("fig04_single_capsule_vs_ca", 8, 8),
        ("fig05_particle_stress_vs_time", 6, 6),
        ("fig06_radii_vs_ca", 6, 6),
        ("fig08_relative_viscosity", 8, 8),
        ("fig09_deformation_vs_ca_eff", 6, 6),
        ("fig10_inclination_vs_ca_eff", 6, 6),
        ("fig11_loading_time_vs_ca_eff", 6, 6),
        ("fig12_viscous_stress_fraction", 3, 3),
        ("fig13_frequency_vs_ca_eff", 6, 6),
        ("fig14_radii_vs_ca_eff", 18, 18),
    ];
    let got: Vec<(&str, usize, usize)> = written
        .iter()
        .map(|w| (w.name.as_str(), w.series, w.legend))
        .collect();
    assert_eq!(got, expected);
    for w in &written {
        assert_eq!(w.empty_panels, 0, "{}", w.name);
        let (width, height, pixels) = decode_png(&w.png);
        assert!(width >= 500 && height >= 400, "{}", w.name);
        // Drawn: markers' outlines and text are dark, the Bq = 50 series' colour appears.
        let dark = pixels
            .chunks_exact(3)
            .filter(|p| p.iter().all(|&c| c < 60))
            .count();
        assert!(dark > 2000, "{}: {dark} dark pixels", w.name);
        let svg = std::fs::read_to_string(&w.svg).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{}",
            w.name
        );
        // One legend entry per labelled series: its text appears in the SVG, outside every
        // panel's data frame.
        let texts = svg_texts(&svg);
        let frames = svg_frames(&svg);
        assert!(!frames.is_empty(), "{}: no data frame", w.name);
        let labels: Vec<&SvgText> = texts
            .iter()
            .filter(|t| t.text.starts_with("Bq = "))
            .collect();
        assert!(
            labels.len() >= w.legend.min(2),
            "{}: {} legend texts",
            w.name,
            labels.len()
        );
        for t in &labels {
            for &(x, y, fw, fh) in &frames {
                let inside = t.x >= x && t.x <= x + fw && t.y + t.size >= y && t.y <= y + fh;
                assert!(
                    !inside,
                    "{}: legend {:?} inside the frame {x},{y},{fw},{fh}",
                    w.name, t.text
                );
            }
        }
        // Tick labels are round numbers with a true minus sign, never "−0".
        for t in &texts {
            let rest = t.text.trim_start_matches(['-', '−']);
            let negative_zero = rest.len() < t.text.len() && rest.parse::<f64>() == Ok(0.0);
            assert!(!negative_zero, "{}: tick {:?}", w.name, t.text);
            assert!(
                !(t.text.starts_with('-') && t.text[1..].parse::<f64>().is_ok()),
                "{}: hyphen for minus in {:?}",
                w.name,
                t.text
            );
        }
    }
    // Fig. 8 (b) has the two theory lines; Fig. 5 the three stress parts; the axis labels say
    // what is plotted.
    let svg = std::fs::read_to_string(dir.join("figures/fig08_relative_viscosity.svg")).unwrap();
    assert!(svg.contains("Einstein") && svg.contains("Batchelor"));
    let svg =
        std::fs::read_to_string(dir.join("figures/fig05_particle_stress_vs_time.svg")).unwrap();
    for part in ["elastic", "viscous", "total"] {
        assert!(svg.contains(&format!("Bq = 50, {part}")), "{part}");
    }
    let svg =
        std::fs::read_to_string(dir.join("figures/fig11_loading_time_vs_ca_eff.svg")).unwrap();
    // (Compared without spaces: the SVG's text elements are trimmed.)
    let squeeze = |t: &str| t.split_whitespace().collect::<String>();
    let all_text: String = squeeze(
        &svg_texts(&svg)
            .into_iter()
            .map(|t| t.text)
            .collect::<String>(),
    );
    let plain = |t: &str| squeeze(&capsflow::analysis::text::plain(t));
    assert!(
        all_text.contains(&plain("Ca_{eff} = Ca μ_{r}")) && all_text.contains(&plain("⟨t_{L}⟩/t*")),
        "{all_text}"
    );
    // Typeset: the subscript is a smaller text element of its own.
    let texts = svg_texts(&svg);
    let pairs: Vec<(&SvgText, &SvgText)> = texts
        .windows(2)
        .filter(|w| w[0].text == "Ca" && w[1].text == "eff")
        .map(|w| (&w[0], &w[1]))
        .collect();
    assert!(!pairs.is_empty());
    for (ca, eff) in pairs {
        assert!(
            eff.size < 0.8 * ca.size && eff.y > ca.y && eff.x > ca.x,
            "{eff:?} after {ca:?}"
        );
    }

    // Without the run folders and μ_r columns, every figure is still written; the empty ones
    // say why.
    let bare = tmpdir("plot-bare");
    std::fs::write(
        bare.join("summary.csv"),
        "run,Ca,Bq,phi,N,D_bar,converged\na,0.1,0,0.001,1,0.1,1\nb,0.2,0,0.001,1,0.2,0\n",
    )
    .unwrap();
    let o = bin().arg("plot").arg(&bare).output().unwrap();
    let err = ok(o);
    assert!(
        err.contains("fig08_relative_viscosity: 0 series") && err.contains("no data"),
        "{err}"
    );
    let n = std::fs::read_dir(bare.join("figures")).unwrap().count();
    assert_eq!(n, 2 * expected.len());
    // The note names what is really missing: these are single-capsule runs only.
    let svg = std::fs::read_to_string(bare.join("figures/fig08_relative_viscosity.svg")).unwrap();
    assert!(
        svg.contains("no suspension runs (N &gt; 1) in summary.csv"),
        "{svg}"
    );
    // Suspension runs without μ_r: the note says that μ_r is what is missing.
    std::fs::write(
        bare.join("summary.csv"),
        "run,Ca,Bq,phi,N,D_bar,converged\nc,0.1,0,0.1,10,0.1,1\n",
    )
    .unwrap();
    ok(bin().arg("plot").arg(&bare).output().unwrap());
    let svg = std::fs::read_to_string(bare.join("figures/fig08_relative_viscosity.svg")).unwrap();
    assert!(
        svg.contains("no μ_r in summary.csv for the suspension runs"),
        "{svg}"
    );
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&bare).ok();
}

/// The presets expand to the grids their comments describe, and their single-capsule points
/// (which need no [suspension] section) load as configurations.
#[test]
fn presets_expand_to_their_grids() {
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
    for (file, points, singles) in [
        ("paper_sweep.toml", 120, 20),
        ("quick_sweep.toml", 48, 16),
        ("results_sweep.toml", 80, 20),
    ] {
        let sweep = capsflow::sweep::SweepFile::load(&examples.join(file)).unwrap();
        assert!(sweep.base.exists(), "{file}: {}", sweep.base.display());
        let pts = sweep.points().unwrap();
        assert_eq!(pts.len(), points, "{file}");
        let single: Vec<_> = pts
            .iter()
            .filter(|p| p.name.starts_with("centres="))
            .collect();
        assert_eq!(single.len(), singles, "{file}");
        for p in single {
            let l = capsflow::config::load(&sweep.base, &p.overrides)
                .unwrap_or_else(|e| panic!("{file}: {}: {e}", p.name));
            assert!(l.config.run.checkpoint_every > 0.0);
        }
    }
    // docs/results.md's preset: every point loads (its suspensions come from [grid], not from
    // the base), and each sees at least 5 strain units (duration × Ca).
    let sweep = capsflow::sweep::SweepFile::load(&examples.join("results_sweep.toml")).unwrap();
    for p in sweep.points().unwrap() {
        let l = capsflow::config::load(&sweep.base, &p.overrides)
            .unwrap_or_else(|e| panic!("results_sweep.toml: {}: {e}", p.name));
        let c = &l.config;
        let strain = c.run.duration.unwrap() * c.capsule.as_ref().unwrap().capillary;
        assert!(strain >= 5.0 - 1e-9, "{}: {strain} strain units", p.name);
        assert_eq!(c.domain.size, [48, 48, 48], "{}", p.name);
    }
}

/// SIGTERM to the sweep mid-run: the running point checkpoints and stops, the sweep exits with
/// 128 + 15; the next sweep resumes it to the result of an uninterrupted run.
#[test]
fn a_killed_sweep_resumes_its_point() {
    // 12 t* at Ca = 0.4: 10 368 steps, a few seconds; checkpoints every t*.
    let dir = sweep_setup(
        "kill",
        "[grid]\n\"capsule.capillary\" = [0.4]\n[set]\n\"run.duration\" = 12.0\n",
    );
    let out = dir.join("out");
    let point = out.join("capillary=0.4");
    let sweep = || {
        let mut cmd = bin();
        cmd.arg("sweep")
            .arg(dir.join("s.toml"))
            .arg("--out")
            .arg(&out)
            .args(["--threads", "1", "--quiet"]);
        cmd
    };
    let mut child = sweep().stderr(std::process::Stdio::null()).spawn().unwrap();
    // Wait for the point's first scheduled checkpoint after step 0, then stop the sweep.
    let t0 = std::time::Instant::now();
    while capsflow::io::checkpoint::list(&point.join("checkpoints")).map_or(0, |l| l.len()) < 2 {
        assert!(t0.elapsed().as_secs() < 60, "no checkpoint appeared");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(
        status.code(),
        Some(128 + 15),
        "the sweep was not interrupted"
    );
    assert!(!point.join("summary.json").exists());
    assert_eq!(
        capsflow::sweep::state_of(&point),
        capsflow::sweep::State::Interrupted
    );
    let o = sweep().output().unwrap();
    ok(o);
    assert!(std::fs::read_to_string(point.join("sweep.log"))
        .unwrap()
        .contains("resuming from"));
    // The same point uninterrupted.
    let sets = [
        "run.duration=12.0",
        "capsule.capillary=0.4",
        "run.checkpoint_every=1.0",
    ];
    run_tiny(&dir, &dir.join("reference"), &sets, &[]);
    assert_eq!(
        std::fs::read_to_string(point.join("capsules.csv")).unwrap(),
        std::fs::read_to_string(dir.join("reference/capsules.csv")).unwrap()
    );
    std::fs::remove_dir_all(&dir).ok();
}
