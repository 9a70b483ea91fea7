//! Numbers as the session format writes them: decimal with `.`, exponent allowed
//! (`1e-5`); NaN, infinity and empty fields are invalid everywhere.

/// Parses a decimal number by the session format's grammar
/// `[+-]? (digits [. digits?] | . digits) ([eE] [+-]? digits)?`, or says why it is not one.
pub fn parse_decimal(text: &str) -> Result<f64, String> {
    if text.is_empty() {
        return Err("empty value; a number is required".to_string());
    }
    let lower = text.to_ascii_lowercase();
    let bare = lower.trim_start_matches(['+', '-']);
    if matches!(bare, "nan" | ".nan" | "inf" | ".inf" | "infinity") {
        return Err(format!(
            "`{text}` is not a finite number (NaN and infinity are invalid)"
        ));
    }
    if !grammar_ok(text.as_bytes()) {
        if text.contains(',') && grammar_ok(text.replace(',', ".").as_bytes()) {
            return Err(format!("`{text}` uses `,` as the decimal point; write `.`"));
        }
        return Err(format!("`{text}` is not a decimal number"));
    }
    match text.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(format!("`{text}` is out of the range of a double")),
    }
}

fn grammar_ok(b: &[u8]) -> bool {
    let at = |i: usize| b.get(i).copied();
    let digits_from = |mut i: usize| {
        while at(i).is_some_and(|c| c.is_ascii_digit()) {
            i += 1;
        }
        i
    };
    let mut i = 0;
    if matches!(at(i), Some(b'+' | b'-')) {
        i += 1;
    }
    let int_start = i;
    i = digits_from(i);
    let int_digits = i - int_start;
    let mut frac_digits = 0;
    if at(i) == Some(b'.') {
        let s = i + 1;
        i = digits_from(s);
        frac_digits = i - s;
    }
    if int_digits == 0 && frac_digits == 0 {
        return false;
    }
    if matches!(at(i), Some(b'e' | b'E')) {
        i += 1;
        if matches!(at(i), Some(b'+' | b'-')) {
            i += 1;
        }
        let s = i;
        i = digits_from(s);
        if i == s {
            return false;
        }
    }
    i == b.len()
}

#[cfg(test)]
#[allow(clippy::indexing_slicing)]
mod tests {
    use super::parse_decimal;

    #[test]
    fn accepts_the_format_grammar() {
        for (t, x) in [
            ("12.5", 12.5),
            ("-3.25", -3.25),
            ("1e-5", 1e-5),
            ("+.5", 0.5),
            ("7.", 7.0),
            ("0", 0.0),
        ] {
            assert_eq!(parse_decimal(t), Ok(x), "{t}");
        }
    }

    #[test]
    fn rejects_what_the_format_forbids() {
        assert_eq!(
            parse_decimal("NaN").unwrap_err(),
            "`NaN` is not a finite number (NaN and infinity are invalid)"
        );
        assert_eq!(
            parse_decimal("-inf").unwrap_err(),
            "`-inf` is not a finite number (NaN and infinity are invalid)"
        );
        assert_eq!(
            parse_decimal("1,5").unwrap_err(),
            "`1,5` uses `,` as the decimal point; write `.`"
        );
        assert_eq!(
            parse_decimal("").unwrap_err(),
            "empty value; a number is required"
        );
        assert_eq!(
            parse_decimal("0x10").unwrap_err(),
            "`0x10` is not a decimal number"
        );
        assert_eq!(
            parse_decimal("1e999").unwrap_err(),
            "`1e999` is out of the range of a double"
        );
        assert!(
            parse_decimal(" 1").is_err()
                && parse_decimal("1e").is_err()
                && parse_decimal(".").is_err()
        );
    }
}
