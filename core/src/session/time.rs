//! `recorded_at`: an RFC 3339 timestamp with offset. Its UTC date is the session's date.

use std::fmt;

/// A point in time read from an RFC 3339 string; the text is kept as written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Timestamp {
    /// As written in session.yaml.
    pub text: String,
    /// Seconds since 1970-01-01T00:00:00Z (leap second 60 is folded onto the next second).
    pub unix_seconds: i64,
    /// Fraction of the second, in nanoseconds (truncated beyond 9 digits).
    pub nanos: u32,
}

impl Timestamp {
    /// Parses `YYYY-MM-DDTHH:MM:SS[.frac](Z|±HH:MM)`; `t`, `z` and a space for `T` are
    /// accepted as RFC 3339 allows.
    pub fn parse(text: &str) -> Result<Self, String> {
        let bad = || {
            format!("`{text}` is not an RFC 3339 timestamp with offset (e.g. 2026-12-01T02:00:00Z)")
        };
        let b = text.as_bytes();
        if b.len() < 20 {
            return Err(bad());
        }
        let num = |s: usize, n: usize| -> Option<i64> {
            let part = b.get(s..s + n)?;
            if !part.iter().all(u8::is_ascii_digit) {
                return None;
            }
            std::str::from_utf8(part).ok()?.parse().ok()
        };
        let at = |i: usize| b.get(i).copied().unwrap_or(0);
        let sep_ok = at(4) == b'-'
            && at(7) == b'-'
            && matches!(at(10), b'T' | b't' | b' ')
            && at(13) == b':'
            && at(16) == b':';
        let (Some(year), Some(month), Some(day), Some(hour), Some(minute), Some(second)) = (
            num(0, 4),
            num(5, 2),
            num(8, 2),
            num(11, 2),
            num(14, 2),
            num(17, 2),
        ) else {
            return Err(bad());
        };
        if !sep_ok {
            return Err(bad());
        }
        let mut i = 19;
        let mut nanos: u32 = 0;
        if b.get(i) == Some(&b'.') {
            i += 1;
            let start = i;
            while let Some(&c) = b.get(i)
                && c.is_ascii_digit()
            {
                if i - start < 9 {
                    nanos = nanos * 10 + u32::from(c - b'0');
                }
                i += 1;
            }
            if i == start {
                return Err(bad());
            }
            for _ in (i - start)..9 {
                nanos *= 10;
            }
        }
        let offset_minutes = match b.get(i) {
            Some(b'Z' | b'z') if i + 1 == b.len() => 0,
            Some(&sign @ (b'+' | b'-')) if i + 6 == b.len() && at(i + 3) == b':' => {
                let (Some(oh), Some(om)) = (num(i + 1, 2), num(i + 4, 2)) else {
                    return Err(bad());
                };
                if oh > 23 || om > 59 {
                    return Err(bad());
                }
                let m = oh * 60 + om;
                if sign == b'-' { -m } else { m }
            }
            _ => return Err(bad()),
        };
        if !(1..=12).contains(&month)
            || day < 1
            || day > days_in_month(year, month)
            || hour > 23
            || minute > 59
            || second > 60
        {
            return Err(format!("`{text}` is not a valid date and time"));
        }
        let unix_seconds =
            days_from_civil(year, month, day) * 86_400 + hour * 3600 + minute * 60 + second
                - offset_minutes * 60;
        Ok(Self {
            text: text.to_string(),
            unix_seconds,
            nanos,
        })
    }

    /// A timestamp at a whole UTC second, written as `YYYY-MM-DDTHH:MM:SSZ`.
    pub fn from_unix(unix_seconds: i64) -> Self {
        let days = unix_seconds.div_euclid(86_400);
        let secs = unix_seconds.rem_euclid(86_400);
        let (y, m, d) = civil_from_days(days);
        let text = format!(
            "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
            secs / 3600,
            secs % 3600 / 60,
            secs % 60
        );
        Self {
            text,
            unix_seconds,
            nanos: 0,
        }
    }

    /// The UTC calendar date, `YYYY-MM-DD`: the session's date.
    pub fn utc_date(&self) -> String {
        let (y, m, d) = civil_from_days(self.unix_seconds.div_euclid(86_400));
        format!("{y:04}-{m:02}-{d:02}")
    }
}

impl fmt::Display for Timestamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)
    }
}

fn is_leap(y: i64) -> bool {
    (y % 4 == 0 && y % 100 != 0) || y % 400 == 0
}

fn days_in_month(y: i64, m: i64) -> i64 {
    match m {
        2 if is_leap(y) => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        _ => 31,
    }
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
#[allow(clippy::indexing_slicing)]
mod tests {
    use super::Timestamp;

    #[test]
    fn utc_date_follows_the_offset() {
        let t = Timestamp::parse("2026-12-01T00:30:00+01:00").expect("valid");
        assert_eq!(t.utc_date(), "2026-11-30");
        let z = Timestamp::parse("2026-12-01T02:00:00Z").expect("valid");
        assert_eq!(z.unix_seconds - t.unix_seconds, 9000);
        assert_eq!(
            Timestamp::from_unix(z.unix_seconds).text,
            "2026-12-01T02:00:00Z"
        );
        assert_eq!(
            Timestamp::parse("2024-02-29T23:59:59.25-05:00")
                .expect("valid")
                .nanos,
            250_000_000
        );
    }

    #[test]
    fn rejects_bad_timestamps() {
        for t in [
            "2026-12-01",
            "2026-12-01T02:00:00",
            "2026-13-01T00:00:00Z",
            "2025-02-29T00:00:00Z",
            "2026-12-01T24:00:00Z",
        ] {
            assert!(Timestamp::parse(t).is_err(), "{t}");
        }
    }
}
