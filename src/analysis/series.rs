//! A run's `capsules.csv` read back per capsule: the series that the fit, the steady summary
//! and the figures are computed from (post-processing, so that `fit` and `plot` need nothing of
//! the run itself).

use std::path::Path;

use anyhow::{bail, Context, Result};

use crate::io::csv::Table;

/// Rows of a `capsules.csv` by capsule: (time, column values).
pub struct CapsuleSeries {
    pub times: Vec<Vec<f64>>,
    pub columns: Vec<Vec<Vec<f64>>>,
    pub header: Vec<String>,
}

impl CapsuleSeries {
    /// Keeps only the samples at times ≤ `until` (t/t*), for every capsule.
    pub fn truncate_at(&mut self, until: f64) {
        for (t, cols) in self.times.iter_mut().zip(&mut self.columns) {
            let n = t.partition_point(|&v| v <= until);
            t.truncate(n);
            for c in cols.iter_mut() {
                c.truncate(n);
            }
        }
    }
}

/// Reads `capsules.csv` into per-capsule series.
pub fn read_capsules_csv(path: &Path) -> Result<CapsuleSeries> {
    let table = Table::read(path)?;
    let (ti, ci) = (
        table.index("time").context("no time column")?,
        table.index("capsule").context("no capsule column")?,
    );
    let mut times: Vec<Vec<f64>> = Vec::new();
    let mut columns: Vec<Vec<Vec<f64>>> = Vec::new();
    for v in &table.rows {
        let c = v[ci] as usize;
        while times.len() <= c {
            times.push(Vec::new());
            columns.push(vec![Vec::new(); table.header.len()]);
        }
        times[c].push(v[ti]);
        for (k, x) in v.iter().enumerate() {
            columns[c][k].push(*x);
        }
    }
    if times.is_empty() {
        bail!("{}: no capsule rows", path.display());
    }
    Ok(CapsuleSeries {
        times,
        columns,
        header: table.header,
    })
}
