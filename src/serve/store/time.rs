//! Times of the store: Unix seconds (UTC), written as ISO 8601 and read back from the forms a
//! `since` filter takes.

/// Seconds since 1970-01-01 UTC.
pub fn now_unix() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0)
}

/// Milliseconds since 1970-01-01 UTC (the leases of the SQLite index).
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's `days_from_civil`).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// `2025-12-14T03:53:07Z` of Unix seconds.
pub fn iso_utc(secs: i64) -> String {
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Parses a `since` filter: Unix seconds, `YYYY-MM-DD`, or `YYYY-MM-DDTHH:MM[:SS][Z]` (UTC).
pub fn parse_time(text: &str) -> Option<i64> {
    let t = text.trim();
    if let Ok(s) = t.parse::<i64>() {
        return Some(s);
    }
    let t = t.strip_suffix('Z').unwrap_or(t);
    let (date, time) = match t.split_once(['T', ' ']) {
        Some((d, tm)) => (d, Some(tm)),
        None => (t, None),
    };
    let mut dp = date.split('-').map(|s| s.parse::<i64>().ok());
    let (y, m, d) = (dp.next()??, dp.next()??, dp.next()??);
    if dp.next().is_some() || !(1..=12).contains(&m) || !(1..=31).contains(&d) {
        return None;
    }
    let mut secs = days_from_civil(y, m, d) * 86_400;
    if let Some(tm) = time {
        let parts: Vec<Option<i64>> = tm.split(':').map(|s| s.parse::<i64>().ok()).collect();
        let hms: Vec<i64> = parts.into_iter().collect::<Option<_>>()?;
        let (h, mi, s) = match hms.as_slice() {
            [h, mi] => (*h, *mi, 0),
            [h, mi, s] => (*h, *mi, *s),
            _ => return None,
        };
        if !(0..24).contains(&h) || !(0..60).contains(&mi) || !(0..=60).contains(&s) {
            return None;
        }
        secs += h * 3600 + mi * 60 + s;
    }
    Some(secs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_round_trip_against_known_instants() {
        // 2000-03-01 is day 11017; 1970-01-01 is 0; a leap day and a year end
        assert_eq!(iso_utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(iso_utc(11_017 * 86_400), "2000-03-01T00:00:00Z");
        assert_eq!(iso_utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(iso_utc(1_704_067_199), "2023-12-31T23:59:59Z");
        assert_eq!(parse_time("2023-12-31T23:59:59Z"), Some(1_704_067_199));
        assert_eq!(parse_time("2000-02-29"), Some(951_782_400));
        assert_eq!(parse_time("2000-02-29T01:02"), Some(951_782_400 + 3720));
        assert_eq!(parse_time("1700000000"), Some(1_700_000_000));
        for bad in ["", "2000-13-01", "2000-01", "yesterday", "2000-01-01T25:00"] {
            assert_eq!(parse_time(bad), None, "{bad}");
        }
        for s in [-86_400i64, 0, 1, 1_234_567_890, 4_102_444_800] {
            assert_eq!(parse_time(&iso_utc(s)), Some(s), "{s}");
        }
    }
}
