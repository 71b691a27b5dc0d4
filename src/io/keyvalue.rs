//! `key: v1 v2 …` calibration text, as KITTI and CalibAnything write it.

use super::error::ParseError;

/// A parsed `key: values` text; lines without a colon and `#` comments are ignored.
#[derive(Debug, Clone)]
pub struct KeyValueText<'a> {
    entries: Vec<(&'a str, &'a str, usize)>,
}

impl<'a> KeyValueText<'a> {
    pub fn parse(text: &'a str) -> Self {
        let entries = text
            .lines()
            .enumerate()
            .filter(|(_, line)| !line.trim_start().starts_with('#'))
            .filter_map(|(i, line)| {
                let (key, values) = line.split_once(':')?;
                Some((key.trim(), values.trim(), i + 1))
            })
            .collect();
        Self { entries }
    }

    pub fn contains(&self, key: &str) -> bool {
        self.entries.iter().any(|(k, _, _)| *k == key)
    }

    /// The numbers of `key`, which must number one of `expected_lengths`.
    pub fn numbers(&self, key: &str, expected_lengths: &[usize]) -> Result<Vec<f64>, ParseError> {
        let (_, values, line) =
            self.entries.iter().find(|(k, _, _)| *k == key).ok_or_else(|| ParseError::at_key(key, "missing"))?;
        let numbers = values
            .split_whitespace()
            .map(|v| {
                v.parse::<f64>().map_err(|_| ParseError::at_line(*line, format!("`{key}`: `{v}` is not a number")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        if !expected_lengths.contains(&numbers.len()) {
            let wanted: Vec<String> = expected_lengths.iter().map(|n| n.to_string()).collect();
            return Err(ParseError::at_line(
                *line,
                format!("`{key}` has {} numbers, expected {}", numbers.len(), wanted.join(" or ")),
            ));
        }
        Ok(numbers)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_numbers_and_reports_bad_ones_by_line() {
        let kv = KeyValueText::parse("# comment\ncalib_time: 09-Jan-2012 13:57:47\nK: 1 0 2\nT: 1 x\n");
        assert_eq!(kv.numbers("K", &[3]).unwrap(), vec![1.0, 0.0, 2.0]);
        assert!(kv.contains("calib_time"));
        let e = kv.numbers("T", &[2]).unwrap_err();
        assert_eq!(e.to_string(), "line 4: `T`: `x` is not a number");
        assert_eq!(kv.numbers("K", &[9]).unwrap_err().to_string(), "line 3: `K` has 3 numbers, expected 9");
        assert_eq!(kv.numbers("P2", &[12]).unwrap_err().to_string(), "key `P2`: missing");
    }
}
