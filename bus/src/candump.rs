//! The `candump -l` log line: `(1436509052.249713) can0 3A1#08`.
//!
//! This is the format can-utils writes and python-can's `CanutilsLogReader` reads, so every
//! recorded segment can be inspected with standard tools.

use crate::frame::CanFrame;

/// Formats one log line (without the newline).
pub fn format_line(unix_us: u64, iface: &str, frame: &CanFrame) -> String {
    let mut s = String::with_capacity(48);
    write_line(&mut s, unix_us, iface, frame);
    s.pop();
    s
}

/// Appends [`format_line`]'s text and a newline to `out`, allocating nothing when `out` has
/// room: the wire records every frame it delivers, and eleven small `format!`s a frame were
/// ~8 % of its CPU per frame.
pub fn write_line(out: &mut String, unix_us: u64, iface: &str, frame: &CanFrame) {
    out.push('(');
    push_decimal(out, unix_us / 1_000_000, 1);
    out.push('.');
    push_decimal(out, unix_us % 1_000_000, 6);
    out.push_str(") ");
    out.push_str(iface);
    out.push(' ');
    push_frame(out, frame);
    out.push('\n');
}

/// The frame part of a line, `3A1#08`, as candump and the seed's tables write it.
pub fn format_frame(frame: &CanFrame) -> String {
    let mut s = String::with_capacity(20);
    push_frame(&mut s, frame);
    s
}

fn push_frame(out: &mut String, frame: &CanFrame) {
    let id = frame.id();
    for shift in [8, 4, 0] {
        out.push(hex_digit((id >> shift) as u8 & 0xF));
    }
    out.push('#');
    for b in frame.data() {
        out.push(hex_digit(b >> 4));
        out.push(hex_digit(b & 0xF));
    }
}

fn hex_digit(nibble: u8) -> char {
    char::from(b"0123456789ABCDEF"[nibble as usize])
}

/// `value` in decimal, zero-padded to at least `width` digits.
fn push_decimal(out: &mut String, mut value: u64, width: usize) {
    let mut digits = [0u8; 20];
    let mut n = 0;
    while value > 0 || n < width {
        digits[n] = b'0' + (value % 10) as u8;
        value /= 10;
        n += 1;
    }
    for d in digits[..n].iter().rev() {
        out.push(char::from(*d));
    }
}

/// A line that is not a candump log line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("not a candump -l line: {0}")]
pub struct ParseError(pub &'static str);

/// Parses one log line into (unix microseconds, interface, frame).
pub fn parse_line(line: &str) -> Result<(u64, String, CanFrame), ParseError> {
    let line = line.trim_end();
    let rest = line.strip_prefix('(').ok_or(ParseError("missing '('"))?;
    let (ts, rest) = rest.split_once(')').ok_or(ParseError("missing ')'"))?;
    let (secs, micros) = ts
        .split_once('.')
        .ok_or(ParseError("timestamp without '.'"))?;
    let secs: u64 = secs.parse().map_err(|_| ParseError("bad seconds"))?;
    if micros.len() != 6 {
        return Err(ParseError("timestamp needs 6 fractional digits"));
    }
    let micros: u64 = micros.parse().map_err(|_| ParseError("bad microseconds"))?;
    let mut parts = rest.split_whitespace();
    let iface = parts
        .next()
        .ok_or(ParseError("missing interface"))?
        .to_string();
    let frame = parts.next().ok_or(ParseError("missing frame"))?;
    let (id, data) = frame
        .split_once('#')
        .ok_or(ParseError("frame without '#'"))?;
    if id.len() != 3 {
        return Err(ParseError("standard ids have 3 hex digits"));
    }
    let id = u16::from_str_radix(id, 16).map_err(|_| ParseError("bad id"))?;
    if data.len() % 2 != 0 {
        return Err(ParseError("odd number of data digits"));
    }
    // Hex digits are ASCII: anything else would split a character below.
    if !data.is_ascii() {
        return Err(ParseError("bad data"));
    }
    let bytes: Result<Vec<u8>, _> = (0..data.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&data[i..i + 2], 16))
        .collect();
    let bytes = bytes.map_err(|_| ParseError("bad data"))?;
    let frame = CanFrame::new(id, &bytes).map_err(|_| ParseError("id or length out of range"))?;
    // A stamp past u64 microseconds (a corrupt line) is an error, not an overflow.
    let us = secs
        .checked_mul(1_000_000)
        .and_then(|s| s.checked_add(micros))
        .ok_or(ParseError("timestamp out of range"))?;
    Ok((us, iface, frame))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_like_candump() {
        let f = CanFrame::new(0x3A1, &[0x08]).unwrap();
        assert_eq!(
            format_line(1_436_509_052_249_713, "can0", &f),
            "(1436509052.249713) can0 3A1#08"
        );
        let empty = CanFrame::new(0x001, &[]).unwrap();
        assert_eq!(format_line(5, "can1", &empty), "(0.000005) can1 001#");
    }

    #[test]
    fn parses_what_it_writes() {
        let f = CanFrame::new(0x7FF, &[1, 2, 0xAB]).unwrap();
        let line = format_line(1_700_000_000_000_001, "can0", &f);
        assert_eq!(
            parse_line(&line),
            Ok((1_700_000_000_000_001, "can0".into(), f))
        );
        assert!(parse_line("(1.5) can0 123#").is_err());
        assert!(parse_line("(1.000000) can0 800#").is_err());
        assert!(parse_line("(1.000000) can0 123#0").is_err());
        // Corrupt lines that once panicked: a stamp past u64 microseconds, non-ASCII data.
        assert!(parse_line("(99999999999999.999999) can0 712#05").is_err());
        assert!(parse_line("(1.000000) can0 123#a\u{e9}a").is_err());
    }

    proptest::proptest! {
        /// The allocation-free writer says exactly what the `format!` form said.
        #[test]
        fn write_line_matches_the_formatted_form(
            unix_us in proptest::prelude::any::<u64>(),
            id in 0u16..=0x7FF,
            data in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..=8),
        ) {
            let f = CanFrame::new(id, &data).unwrap();
            let hex: String = data.iter().map(|b| format!("{b:02X}")).collect();
            let expected = format!(
                "({}.{:06}) can3 {:03X}#{hex}\n",
                unix_us / 1_000_000,
                unix_us % 1_000_000,
                id
            );
            let mut out = String::from("before\n");
            write_line(&mut out, unix_us, "can3", &f);
            proptest::prop_assert_eq!(out, format!("before\n{expected}"));
            proptest::prop_assert_eq!(format_line(unix_us, "can3", &f), expected.trim_end());
        }
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_lines_never_panic(line in "\\PC{0,60}") {
            let _ = parse_line(&line);
        }

        #[test]
        fn every_frame_round_trips(id in 0u16..=0x7FF, data in proptest::collection::vec(proptest::num::u8::ANY, 0..=8), us in 0u64..4_000_000_000_000_000) {
            let f = CanFrame::new(id, &data).unwrap();
            let line = format_line(us, "can3", &f);
            proptest::prop_assert_eq!(parse_line(&line), Ok((us, "can3".to_string(), f)));
        }
    }
}
