//! Format: numbers as a reader wants them in text output (digit groups, no
//! spurious decimals).

/// An integer with thin groups of three digits: `2486` → `2 486`.
pub fn grouped(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(' ');
        }
        out.push(c);
    }
    out
}

/// A rate per second: whole numbers in thin groups from 100 on
/// (`2 486 /s`), three significant digits below (`26.2 /s`, `0.412 /s`).
pub fn rate(per_s: f64) -> String {
    let x = per_s.abs();
    let body = if !per_s.is_finite() {
        "-".to_string()
    } else if x >= 99.5 {
        grouped(x.round() as u64)
    } else if x >= 9.995 {
        format!("{x:.1}")
    } else if x >= 0.9995 {
        format!("{x:.2}")
    } else {
        format!("{x:.3}")
    };
    format!("{body} /s")
}

/// `n` and the noun, singular for one: `1 thread`, `2 threads`, `1 000 realizations`.
pub fn count(n: u64, noun: &str) -> String {
    format!("{} {noun}{}", grouped(n), if n == 1 { "" } else { "s" })
}

/// The name serde gives a unit enum value (the JSON spelling, e.g.
/// `refracted`), so that text and JSON output spell it alike.
pub fn name<T: serde::Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(_) => "?".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::{count, grouped, name, rate};

    #[test]
    fn rates_counts_and_names_read_cleanly() {
        assert_eq!(rate(2486.3), "2 486 /s");
        assert_eq!(rate(262.4865), "262 /s");
        assert_eq!(rate(26.24865), "26.2 /s");
        assert_eq!(rate(2.624865), "2.62 /s");
        assert_eq!(rate(0.4123), "0.412 /s");
        assert_eq!(count(1, "thread"), "1 thread");
        assert_eq!(count(2, "thread"), "2 threads");
        assert_eq!(count(10000, "realization"), "10 000 realizations");
        assert_eq!(
            name(&crate::exact::continuum::Crossing::Refracted),
            "refracted"
        );
        assert_eq!(name(&crate::exact::continuum::Crossing::None), "none");
    }

    #[test]
    fn groups_of_three_from_the_right() {
        assert_eq!(grouped(0), "0");
        assert_eq!(grouped(999), "999");
        assert_eq!(grouped(2486), "2 486");
        assert_eq!(grouped(1_000_000), "1 000 000");
    }
}
