//! How the programs write numbers: one rule for people (terminal tables, Markdown, HTML), one
//! for programs (CSV, JSON Lines).
//!
//! - [`number`] / [`cell`]: for people, three decimals (`0.250`, `12.000`), or three
//!   significant digits in scientific notation (`1.23e-4`, `2.50e5`) where three decimals
//!   would show nothing or too much (magnitudes under 0.001 or from 100 000 up; 0 stays
//!   `0.000`). [`cell`] writes `-` for a value that is absent.
//! - [`p_value`]: a p-value for people, four decimals, or two significant digits below
//!   0.0001 (`3.2e-5`), in the same width.
//! - [`short`] / [`relative`]: where room is short (a comparison's cells, a verdict's
//!   sentence), three significant digits (`76.3`, `0.00200`), and a relative change as
//!   `+16%` or, from ten times up, `×120`.
//! - [`fitting`]: the unit a person reads values in: seconds as s, ms or µs and metres as m
//!   or mm, by the largest magnitude shown together (a planning time of 4.52e-6 s reads
//!   `4.520` in µs); powers written ² and ³.
//!
//! Each output writes an absent value its own way around these (`-` in terminal tables, `–`
//! in HTML), as the people reading it expect.
//! - [`machine`]: for programs, the shortest text that reads back as the same `f64`
//!   (`0.1`, `12`, `1e-7`), and an empty cell for a value that is absent.
//!
//! And one rule for text from outside (names of planners, maps, robots, labels, tasks,
//! reasons) in every output a terminal or a spreadsheet shows:
//!
//! - [`visible`]: every control character (C0, DEL, C1: `char::is_control`) written as Rust
//!   writes it escaped, `\u{1b}` for ESC, `\u{d}` for a carriage return, so that no escape
//!   sequence reaches a terminal raw; the rest as it is.
//! - [`csv_text`]: a CSV text cell: [`visible`], and a leading `'` when the text starts with
//!   `=`, `+`, `-`, `@`, a tab or a carriage return (OWASP's rule against formula injection),
//!   so that a spreadsheet shows it as text. Numeric cells are not text cells: `-1.5` stays a
//!   number.
//!
//! ```
//! use fleet_edge::format::{cell, csv_text, machine, number, p_value, visible};
//!
//! assert_eq!(number(0.25), "0.250");
//! assert_eq!(number(0.000123), "1.23e-4");
//! assert_eq!(cell(None), "-");
//! assert_eq!(p_value(0.0000321), "3.2e-5");
//! assert_eq!(machine(Some(0.1)), "0.1");
//! assert_eq!(machine(None), "");
//! assert_eq!(visible("dwa\u{1b}[2J"), "dwa\\u{1b}[2J");
//! let planning = fleet_edge::format::fitting("s", 4.52e-6);
//! assert_eq!((planning.unit.as_str(), planning.number(4.52e-6)), ("µs", "4.520".to_owned()));
//! assert_eq!(fleet_edge::format::fitting("m/s^2", 0.5).unit, "m/s²");
//! assert_eq!(csv_text("=1+2"), "'=1+2");
//! assert_eq!(csv_text("\tx"), "'\\u{9}x");
//! ```

/// A number for people: three decimals, or three significant digits in scientific notation
/// for magnitudes under 0.001 or from 100 000 up.
pub fn number(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e5 || v.abs() < 1e-3) {
        format!("{v:.2e}")
    } else {
        format!("{v:.3}")
    }
}

/// A value for people, as [`number`]; `-` when it is absent.
pub fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), number)
}

/// A p-value for people: four decimals, or two significant digits below 0.0001.
pub fn p_value(p: f64) -> String {
    if p < 1e-4 {
        format!("{p:.1e}")
    } else {
        format!("{p:.4}")
    }
}

/// A number for people in a few characters, where a table or a sentence is short of room:
/// three significant digits (`76.3`, `-12.1`, `0.00200`, `354`), scientific notation as
/// [`number`] writes it outside a thousandth to a hundred thousand; `0` for zero.
pub fn short(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        return "0".to_owned();
    }
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.2e}");
    }
    let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
    format!("{v:.decimals$}")
}

/// A relative change for people: `+16%`, `-4%`; from ten times up as a factor (`×120`), where
/// percent would be a long number.
pub fn relative(r: f64) -> String {
    if r.is_finite() && r.abs() < 10.0 {
        format!("{:+.0}%", r * 100.0)
    } else if r.is_finite() {
        format!("×{:.0}", 1.0 + r)
    } else {
        "-".to_owned()
    }
}

/// A unit for people, and the factor that turns values of the original unit into it.
#[derive(Debug, Clone, PartialEq)]
pub struct Scaled {
    /// The unit as people write it (`µs`, `mm`, `m²`, `m/s²`); empty for a ratio.
    pub unit: String,
    /// What a value in the original unit is multiplied by.
    pub factor: f64,
}

impl Scaled {
    /// `value` in this unit, as [`number`] writes it.
    pub fn number(&self, value: f64) -> String {
        number(value * self.factor)
    }

    /// `value` in this unit, as [`short`] writes it.
    pub fn short(&self, value: f64) -> String {
        short(value * self.factor)
    }

    /// ` unit` after a number, or nothing for a ratio.
    pub fn suffix(&self) -> String {
        if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        }
    }

    /// `[unit]` for a header, or nothing for a ratio.
    pub fn bracketed(&self) -> String {
        if self.unit.is_empty() {
            String::new()
        } else {
            format!(" [{}]", self.unit)
        }
    }
}

/// The unit values given in `unit` (as the metrics name theirs: `s`, `m`, `m^2`, `m/s^2`,
/// `1`, `%`, `count`) are best read in, when the largest magnitude shown together is
/// `magnitude`: seconds from 1 s up as s, from 1 ms as ms, below as µs; metres from 0.1 m up
/// as m, below as mm; square metres below 0.01 as cm²; accelerations and jerks below 0.1 in
/// mm/s² and mm/s³; other units as they are, powers written ² and ³, `1` and `count` as no unit.
pub fn fitting(unit: &str, magnitude: f64) -> Scaled {
    let magnitude = if magnitude.is_finite() {
        magnitude.abs()
    } else {
        0.0
    };
    let (unit, factor) = match unit {
        "s" if magnitude > 0.0 && magnitude < 1e-3 => ("µs", 1e6),
        "s" if magnitude > 0.0 && magnitude < 1.0 => ("ms", 1e3),
        "m" if magnitude > 0.0 && magnitude < 0.1 => ("mm", 1e3),
        "m^2" if magnitude > 0.0 && magnitude < 0.01 => ("cm^2", 1e4),
        "m/s^2" if magnitude > 0.0 && magnitude < 0.1 => ("mm/s^2", 1e3),
        "m/s^3" if magnitude > 0.0 && magnitude < 0.1 => ("mm/s^3", 1e3),
        "1" | "count" => ("", 1.0),
        other => (other, 1.0),
    };
    Scaled {
        unit: unit.replace("^2", "²").replace("^3", "³"),
        factor,
    }
}

/// A value for programs: the shortest text that reads back as the same `f64`; empty when it
/// is absent.
pub fn machine(v: Option<f64>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

/// Text for a terminal, Markdown or CSV: each control character as `\u{<hex>}`; borrowed when
/// there is none.
pub fn visible(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.chars().any(char::is_control) {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 8);
    for c in text.chars() {
        if c.is_control() {
            out.push_str(&format!("\\u{{{:x}}}", u32::from(c)));
        } else {
            out.push(c);
        }
    }
    std::borrow::Cow::Owned(out)
}

/// A CSV text cell: [`visible`], with a leading `'` when the text starts with `=`, `+`, `-`,
/// `@`, a tab or a carriage return.
pub fn csv_text(text: &str) -> String {
    let formula = text.starts_with(['=', '+', '-', '@', '\t', '\r']);
    let shown = visible(text);
    if formula {
        format!("'{shown}")
    } else {
        shown.into_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_numbers_keep_three_significant_digits() {
        assert_eq!(short(76.282), "76.3");
        assert_eq!(short(-12.1), "-12.1");
        assert_eq!(short(0.002), "0.00200");
        assert_eq!(short(353.597), "354");
        assert_eq!(short(0.0), "0");
        assert_eq!(short(1.5e-4), "1.50e-4");
        assert_eq!(short(2.5e6), "2.50e6");
        assert_eq!(relative(-0.0667), "-7%");
        assert_eq!(relative(0.16), "+16%");
        assert_eq!(relative(119.45), "×120");
        assert_eq!(relative(f64::NAN), "-");
    }

    #[test]
    fn units_fit_the_values_shown() {
        let u = |unit: &str, m: f64| {
            let s = fitting(unit, m);
            (s.unit, s.factor)
        };
        assert_eq!(u("s", 43.2), ("s".into(), 1.0));
        assert_eq!(u("s", 1.0), ("s".into(), 1.0));
        assert_eq!(u("s", 0.999), ("ms".into(), 1e3));
        assert_eq!(u("s", 1e-3), ("ms".into(), 1e3));
        assert_eq!(u("s", 9.99e-4), ("µs".into(), 1e6));
        assert_eq!(u("s", 0.0), ("s".into(), 1.0));
        assert_eq!(u("s", f64::NAN), ("s".into(), 1.0));
        assert_eq!(u("m", 0.25), ("m".into(), 1.0));
        assert_eq!(u("m", -0.05), ("mm".into(), 1e3));
        assert_eq!(u("m^2", 0.01), ("m²".into(), 1.0));
        assert_eq!(u("m^2", 0.00191), ("cm²".into(), 1e4));
        assert_eq!(u("m/s^2", 0.0635), ("mm/s²".into(), 1e3));
        assert_eq!(u("m/s^3", 2.0), ("m/s³".into(), 1.0));
        assert_eq!(u("1", 0.5), (String::new(), 1.0));
        assert_eq!(fitting("1", 0.5).bracketed(), "");
        assert_eq!(fitting("s", 0.02).bracketed(), " [ms]");
        assert_eq!(fitting("s", 0.02).number(0.0123), "12.300");
    }

    #[test]
    fn numbers_for_people_switch_to_scientific_outside_a_thousandth_to_a_hundred_thousand() {
        assert_eq!(number(0.0), "0.000");
        assert_eq!(number(0.001), "0.001");
        assert_eq!(number(0.000_999), "9.99e-4");
        assert_eq!(number(-0.000_123_4), "-1.23e-4");
        assert_eq!(number(1.0), "1.000");
        assert_eq!(number(99_999.5), "99999.500");
        assert_eq!(number(100_000.0), "1.00e5");
        assert_eq!(number(-250_000.0), "-2.50e5");
        assert_eq!(cell(Some(2.5)), "2.500");
        assert_eq!(cell(None), "-");
    }

    #[test]
    fn p_values_keep_four_decimals_or_two_significant_digits() {
        assert_eq!(p_value(0.5), "0.5000");
        assert_eq!(p_value(0.0001), "0.0001");
        assert_eq!(p_value(0.000_099), "9.9e-5");
        assert_eq!(p_value(2.0 / 4096.0 / 10.0), "4.9e-5");
    }

    #[test]
    fn values_for_programs_read_back_as_the_same_number() {
        for v in [0.1, 1.0 / 3.0, 12.0, 1e-7, -2.5e300, f64::MIN_POSITIVE] {
            let text = machine(Some(v));
            assert_eq!(text.parse::<f64>().ok(), Some(v), "{text}");
        }
        assert_eq!(machine(Some(12.0)), "12");
        assert_eq!(machine(Some(0.1)), "0.1");
        assert_eq!(machine(None), "");
    }
}
