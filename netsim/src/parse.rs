//! Flag-value parsers for the relay's command line (netem-style values).

/// A command-line value that could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid {what} \"{input}\": {reason}")]
pub struct ParseValueError {
    /// What was expected (`duration`, `probability`, `rate`).
    pub what: &'static str,
    pub input: String,
    pub reason: String,
}

fn error(what: &'static str, input: &str, reason: impl Into<String>) -> ParseValueError {
    ParseValueError { what, input: input.to_string(), reason: reason.into() }
}

/// Reads a duration as seconds: `"100ms"`, `"1.5s"`, `"250us"` (or `µs`),
/// `"10ns"`; a bare number is seconds (`"0.1"`). Must be finite and >= 0.
pub fn parse_duration_s(input: &str) -> Result<f64, ParseValueError> {
    let text = input.trim();
    let split = text.find(|c: char| c.is_alphabetic() || c == 'µ').unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let scale = match unit.trim() {
        "" | "s" | "sec" | "secs" => 1.0,
        "ms" | "msec" | "msecs" => 1e-3,
        "us" | "µs" | "usec" | "usecs" => 1e-6,
        "ns" | "nsec" | "nsecs" => 1e-9,
        other => {
            return Err(error("duration", input, format!("unknown unit \"{other}\" (use s, ms, us or ns)")))
        }
    };
    let value: f64 = number
        .trim()
        .parse()
        .map_err(|_| error("duration", input, "expected a number with an optional unit"))?;
    if !value.is_finite() || value < 0.0 {
        return Err(error("duration", input, "must be finite and >= 0"));
    }
    Ok(value * scale)
}

/// Reads a probability: `"1%"` or `"0.01"`; must be within [0, 1].
pub fn parse_probability(input: &str) -> Result<f64, ParseValueError> {
    let text = input.trim();
    let (number, scale) = match text.strip_suffix('%') {
        Some(percent) => (percent.trim(), 0.01),
        None => (text, 1.0),
    };
    let value: f64 =
        number.parse().map_err(|_| error("probability", input, "expected a number or a percentage"))?;
    let value = value * scale;
    if !(0.0..=1.0).contains(&value) {
        return Err(error("probability", input, "must be within [0, 1] (0% to 100%)"));
    }
    Ok(value)
}

/// Reads a rate as bytes per second, with tc's units: `bit`, `kbit`,
/// `mbit`, `gbit` (bits/s, SI), `kibit`, `mibit`, `gibit` (bits/s, IEC),
/// `bps`, `kbps`, `mbps`, `gbps` (bytes/s, SI); a bare number is bytes/s.
/// Must be finite and >= 0 (0 = unlimited).
pub fn parse_rate_bytes_per_s(input: &str) -> Result<f64, ParseValueError> {
    let text = input.trim();
    let split = text.find(|c: char| c.is_alphabetic()).unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let bytes_per_unit = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "bps" => 1.0,
        "kbps" => 1e3,
        "mbps" => 1e6,
        "gbps" => 1e9,
        "bit" => 1.0 / 8.0,
        "kbit" => 1e3 / 8.0,
        "mbit" => 1e6 / 8.0,
        "gbit" => 1e9 / 8.0,
        "kibit" => 1024.0 / 8.0,
        "mibit" => 1024.0 * 1024.0 / 8.0,
        "gibit" => 1024.0 * 1024.0 * 1024.0 / 8.0,
        other => {
            return Err(error(
                "rate",
                input,
                format!("unknown unit \"{other}\" (use bit, kbit, mbit, gbit, bps, kbps, mbps, gbps)"),
            ))
        }
    };
    let value: f64 =
        number.trim().parse().map_err(|_| error("rate", input, "expected a number with an optional unit"))?;
    if !value.is_finite() || value < 0.0 {
        return Err(error("rate", input, "must be finite and >= 0"));
    }
    Ok(value * bytes_per_unit)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_in_every_unit() {
        // Exact decimal scalings: 1e-12 covers the float rounding.
        for (text, secs) in [
            ("100ms", 0.1),
            ("1.5s", 1.5),
            ("250us", 250e-6),
            ("250µs", 250e-6),
            ("0.1", 0.1),
            (" 20 ms ", 0.02),
            ("7ns", 7e-9),
        ] {
            assert!((parse_duration_s(text).unwrap() - secs).abs() < 1e-12, "{text}");
        }
        for bad in ["", "ms", "-1s", "10 minutes", "1e400", "abc"] {
            assert!(parse_duration_s(bad).is_err(), "{bad}");
        }
        assert_eq!(
            parse_duration_s("5parsecs").unwrap_err().to_string(),
            "invalid duration \"5parsecs\": unknown unit \"parsecs\" (use s, ms, us or ns)"
        );
    }

    #[test]
    fn rates_in_tc_units() {
        // Exact scalings; 1e-9 relative covers the float rounding.
        for (text, bytes) in [
            ("1mbit", 125_000.0),
            ("8kbit", 1000.0),
            ("125kbps", 125_000.0),
            ("1000", 1000.0),
            ("1Mbit", 125_000.0),
            ("8kibit", 1024.0),
            ("0", 0.0),
        ] {
            let got = parse_rate_bytes_per_s(text).unwrap();
            assert!((got - bytes).abs() <= 1e-9 * bytes, "{text}: {got}");
        }
        for bad in ["", "fast", "-1mbit", "10 furlongs"] {
            assert!(parse_rate_bytes_per_s(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn probabilities_as_fraction_or_percent() {
        assert!((parse_probability("1%").unwrap() - 0.01).abs() < 1e-15);
        assert!((parse_probability("0.01").unwrap() - 0.01).abs() < 1e-15);
        assert_eq!(parse_probability("100%").unwrap(), 1.0);
        assert_eq!(parse_probability("0").unwrap(), 0.0);
        for bad in ["150%", "1.5", "-0.1", "x%", "", "NaN"] {
            assert!(parse_probability(bad).is_err(), "{bad}");
        }
        assert_eq!(
            parse_probability("150%").unwrap_err().to_string(),
            "invalid probability \"150%\": must be within [0, 1] (0% to 100%)"
        );
    }
}
