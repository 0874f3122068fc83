//! Where an output came from: the capsflow version and git commit of the binary, the date, the
//! host, the command line and the thread and rank counts, written into `summary.json` and
//! `config.resolved.toml` so that a result can be traced to the code and the run that made it.

use serde::Serialize;

/// The provenance of this process's outputs.
#[derive(Debug, Clone, Serialize)]
pub struct Provenance {
    pub capsflow_version: &'static str,
    /// `git rev-parse HEAD` at build time, "unknown" when built outside a checkout.
    pub git_commit: &'static str,
    /// UTC, ISO 8601 to the second.
    pub date: String,
    pub host: String,
    pub command_line: Vec<String>,
    pub threads: usize,
    pub ranks: usize,
}

/// The provenance now.
pub fn current() -> Provenance {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    Provenance {
        capsflow_version: env!("CARGO_PKG_VERSION"),
        git_commit: env!("CAPSFLOW_GIT_COMMIT"),
        date: utc_date(secs),
        host: host_name(),
        command_line: std::env::args().collect(),
        threads: rayon::current_num_threads(),
        ranks: crate::parallel::world().map_or(1, |c| c.size()),
    }
}

/// The host's name: `/proc/sys/kernel/hostname` (Linux), else `$HOSTNAME`, else "unknown".
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown".into())
}

/// Seconds since 1970-01-01 as "YYYY-MM-DDThh:mm:ssZ" (the proleptic Gregorian calendar; the
/// day number to civil date after Hinnant's `civil_from_days`).
pub fn utc_date(secs: u64) -> String {
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known instants: the epoch, a leap day, the turn of a century that is a leap year.
    #[test]
    fn utc_dates_of_known_instants() {
        assert_eq!(utc_date(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_date(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_date(1_798_675_200 + 3_723), "2026-12-31T01:02:03Z");
        assert_eq!(utc_date(4_107_542_399), "2100-02-28T23:59:59Z");
        let p = current();
        assert_eq!(p.capsflow_version, env!("CARGO_PKG_VERSION"));
        assert!(p.threads >= 1 && p.ranks >= 1 && !p.host.is_empty());
    }
}
