//! The CSV dialect of robocal-session/1: comma-separated, one header row, no quoting, no
//! padding, LF or CRLF line ends. Every field keeps its 1-based line and column so that
//! errors can point at it.

/// One field of a record.
#[derive(Debug, Clone, Copy)]
pub struct Field<'a> {
    pub text: &'a str,
    pub line: u32,
    pub column: u32,
}

/// One line of the file, split at commas.
#[derive(Debug, Clone)]
pub struct Record<'a> {
    pub line: u32,
    pub fields: Vec<Field<'a>>,
}

/// Splits a file into records. A UTF-8 byte-order mark at the start and one final line end are
/// ignored; every other line, blank ones included, is a record.
pub fn records(text: &str) -> Vec<Record<'_>> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let body = text
        .strip_suffix('\n')
        .map(|t| t.strip_suffix('\r').unwrap_or(t))
        .unwrap_or(text);
    if body.is_empty() {
        return Vec::new();
    }
    body.split('\n')
        .enumerate()
        .map(|(i, raw)| {
            let line = u32::try_from(i + 1).unwrap_or(u32::MAX);
            let raw = raw.strip_suffix('\r').unwrap_or(raw);
            let mut fields = Vec::new();
            let mut column = 1u32;
            for part in raw.split(',') {
                fields.push(Field {
                    text: part,
                    line,
                    column,
                });
                column = column
                    .saturating_add(u32::try_from(part.chars().count() + 1).unwrap_or(u32::MAX));
            }
            Record { line, fields }
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::indexing_slicing)]
mod tests {
    use super::records;

    #[test]
    fn fields_know_their_line_and_column() {
        let r = records("\u{feff}a,bb,c\r\n1,,3\r\n");
        assert_eq!(r.len(), 2);
        let cols: Vec<_> = r[1]
            .fields
            .iter()
            .map(|f| (f.text, f.line, f.column))
            .collect();
        assert_eq!(cols, vec![("1", 2, 1), ("", 2, 3), ("3", 2, 4)]);
        assert_eq!(r[0].fields[1].column, 3);
        assert!(records("").is_empty());
    }
}
