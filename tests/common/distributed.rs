//! What the distributed-run tests share (`tests/parallel.rs` on thread ranks, `tests/mpi.rs`
//! through `mpirun`): a flow that varies along every axis, and file-tree comparisons.

use capsflow::fluid::{Fluid, Storage, ZBoundary};
use capsflow::lattice;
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
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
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
