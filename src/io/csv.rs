//! Append-only CSV time series, flushed after every row so that a killed run keeps every row it
//! wrote whole.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;

pub struct CsvWriter {
    /// None: rows are discarded (the ranks of a distributed run other than rank 0).
    out: Option<BufWriter<File>>,
    columns: usize,
}

impl CsvWriter {
    /// A writer that discards its rows: what the ranks other than 0 of a distributed run hold
    /// in place of the files rank 0 writes.
    pub fn discard(header: &[&str]) -> Self {
        Self {
            out: None,
            columns: header.len(),
        }
    }

    /// [`Self::create`] on rank 0 (or in a serial run), [`Self::discard`] elsewhere.
    pub fn create_on_root(path: &Path, header: &[&str]) -> std::io::Result<Self> {
        if crate::parallel::is_root() {
            Self::create(path, header)
        } else {
            Ok(Self::discard(header))
        }
    }

    /// [`Self::resume`] on rank 0 (or in a serial run), [`Self::discard`] elsewhere.
    pub fn resume_on_root(path: &Path, header: &[&str], last_step: u64) -> std::io::Result<Self> {
        if crate::parallel::is_root() {
            Self::resume(path, header, last_step)
        } else {
            Ok(Self::discard(header))
        }
    }

    /// Creates (truncates) `path` and writes the header.
    pub fn create(path: &Path, header: &[&str]) -> std::io::Result<Self> {
        let file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)?;
        let mut out = BufWriter::new(file);
        writeln!(out, "{}", header.join(","))?;
        out.flush()?;
        Ok(Self {
            out: Some(out),
            columns: header.len(),
        })
    }

    /// Reopens the series of a resumed run: keeps the header and the whole rows whose first
    /// field (the step) is at most `last_step`, drops everything after them (later rows and a
    /// torn last line), and appends from there. A missing file is created with the header; a
    /// file with another header is an error.
    pub fn resume(path: &Path, header: &[&str], last_step: u64) -> std::io::Result<Self> {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Self::create(path, header)
            }
            Err(e) => return Err(e),
        };
        let head = header.join(",");
        let mut keep = 0usize;
        let mut first = true;
        for line in bytes.split_inclusive(|&b| b == b'\n') {
            let Some(body) = line.strip_suffix(b"\n") else {
                break; // torn last line
            };
            let Ok(text) = std::str::from_utf8(body) else {
                break;
            };
            if first {
                if text != head {
                    return Err(std::io::Error::other(format!(
                        "{}: header `{text}` is not `{head}`",
                        path.display()
                    )));
                }
                first = false;
            } else {
                let fields: Vec<&str> = text.split(',').collect();
                let step = fields[0].parse::<u64>().ok();
                let whole =
                    fields.len() == header.len() && fields.iter().all(|f| f.parse::<f64>().is_ok());
                if !whole || step.is_none_or(|s| s > last_step) {
                    break;
                }
            }
            keep += line.len();
        }
        if first {
            return Self::create(path, header);
        }
        let file = OpenOptions::new().write(true).open(path)?;
        file.set_len(keep as u64)?;
        drop(file);
        let file = OpenOptions::new().append(true).open(path)?;
        Ok(Self {
            out: Some(BufWriter::new(file)),
            columns: header.len(),
        })
    }

    /// Flushes and forces the rows to disk (before a checkpoint that vouches for them).
    pub fn sync(&mut self) -> std::io::Result<()> {
        let Some(out) = &mut self.out else {
            return Ok(());
        };
        out.flush()?;
        out.get_ref().sync_data()
    }

    /// Writes one row of numbers (shortest round-trip formatting) and flushes it.
    pub fn row(&mut self, values: &[f64]) -> std::io::Result<()> {
        debug_assert_eq!(values.len(), self.columns);
        let Some(out) = &mut self.out else {
            return Ok(());
        };
        let mut line = String::with_capacity(16 * values.len());
        for (k, v) in values.iter().enumerate() {
            if k > 0 {
                line.push(',');
            }
            if v.fract() == 0.0 && v.abs() < 1e15 {
                line.push_str(&format!("{}", *v as i64));
            } else {
                line.push_str(&format!("{v:e}"));
            }
        }
        line.push('\n');
        out.write_all(line.as_bytes())?;
        out.flush()
    }
}

/// A numeric CSV as [`CsvWriter`] writes it: a header and rows of numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    pub header: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    /// Reads `path`; a row that is not numeric or has the wrong number of fields is an error
    /// naming the file and the row.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        use anyhow::{bail, Context};
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .with_context(|| format!("{}: empty", path.display()))?
            .split(',')
            .map(String::from)
            .collect();
        let mut rows = Vec::new();
        for (n, line) in lines.enumerate() {
            let v: Vec<f64> = line
                .split(',')
                .map(str::parse::<f64>)
                .collect::<Result<_, _>>()
                .with_context(|| format!("{}: row {} is not numeric", path.display(), n + 2))?;
            if v.len() != header.len() {
                bail!(
                    "{}: row {} has {} fields, expected {}",
                    path.display(),
                    n + 2,
                    v.len(),
                    header.len()
                );
            }
            rows.push(v);
        }
        Ok(Self { header, rows })
    }

    /// Position of column `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// The values of column `name`.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let k = self.index(name)?;
        Some(self.rows.iter().map(|r| r[k]).collect())
    }

    /// The value of column `name` in `row`.
    pub fn get(&self, row: &[f64], name: &str) -> Option<f64> {
        row.get(self.index(name)?).copied()
    }
}

/// A text CSV cell, quoted (with doubled quotes) when it must be.
pub fn quoted(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

/// Splits one CSV line into cells, honouring RFC 4180 quotes (a quoted cell may hold commas;
/// `""` inside it is one quote).
pub fn split_line(line: &str) -> Vec<String> {
    let mut cells = vec![String::new()];
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                chars.next();
                cells.last_mut().unwrap().push('"');
            }
            ('"', _) => quoted = !quoted,
            (',', false) => cells.push(String::new()),
            (c, _) => cells.last_mut().unwrap().push(c),
        }
    }
    cells
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoted_cells_split_back_to_their_text() {
        let cells = ["plain", "a,b", "say \"hi\"", "", "x y --set d.size=[4,4,4]"];
        let line: Vec<String> = cells.iter().map(|c| quoted(c)).collect();
        assert_eq!(quoted("plain"), "plain");
        assert_eq!(quoted("a,b"), "\"a,b\"");
        assert_eq!(split_line(&line.join(",")), cells);
        assert_eq!(split_line("1,,3"), ["1", "", "3"]);
    }

    #[test]
    fn resume_keeps_whole_rows_up_to_the_step() {
        let dir = std::env::temp_dir().join(format!("capsflow-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.csv");
        std::fs::write(&p, "step,x\n0,1\n10,2.5e0\n20,3\n30,4\n40,5").unwrap();
        let mut w = CsvWriter::resume(&p, &["step", "x"], 20).unwrap();
        w.row(&[30.0, 7.0]).unwrap();
        drop(w);
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            "step,x\n0,1\n10,2.5e0\n20,3\n30,7\n"
        );
        // A torn row before the step is dropped with everything after it.
        std::fs::write(&p, "step,x\n0,1\n10,\n20,3\n").unwrap();
        drop(CsvWriter::resume(&p, &["step", "x"], 20).unwrap());
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "step,x\n0,1\n");
        std::fs::write(&p, "step,y\n0,1\n").unwrap();
        assert!(CsvWriter::resume(&p, &["step", "x"], 20).is_err());
        std::fs::write(&p, "ste").unwrap();
        drop(CsvWriter::resume(&p, &["step", "x"], 20).unwrap());
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "step,x\n");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
