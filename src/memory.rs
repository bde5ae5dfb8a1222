//! Memory budgeting: every large allocation is estimated and checked before it is made.
//!
//! The budget is `SHRS_MAX_MEMORY` when set (bytes, or with a K/M/G/T suffix, powers of
//! 1024), otherwise the kernel's `MemAvailable`. When neither can be read no limit applies.

use crate::error::{Result, ShrsError};

/// The number of bytes shrs may use, and where that figure came from. Refuses a
/// `SHRS_MAX_MEMORY` it cannot read: ignoring it would silently lift the limit.
pub fn budget() -> Result<(u64, &'static str)> {
    match std::env::var("SHRS_MAX_MEMORY") {
        Ok(text) => return parse_size(&text).map(|bytes| (bytes, "limit set by SHRS_MAX_MEMORY")),
        Err(std::env::VarError::NotUnicode(_)) => return Err(refuse("(not valid text)")),
        Err(std::env::VarError::NotPresent) => {}
    }
    Ok(match mem_available() {
        Some(bytes) => (bytes, "available system memory"),
        None => (u64::MAX, "no limit known"),
    })
}

/// Refuse a `SHRS_MAX_MEMORY` that is set but not a size, without reading the system's
/// memory: the cheap check every call makes before its work.
pub fn check_environment() -> Result<()> {
    match std::env::var("SHRS_MAX_MEMORY") {
        Ok(text) => parse_size(&text).map(|_| ()),
        Err(std::env::VarError::NotUnicode(_)) => Err(refuse("(not valid text)")),
        Err(std::env::VarError::NotPresent) => Ok(()),
    }
}

/// Refuse `what` if it needs more than the budget.
pub fn check(what: impl Into<std::borrow::Cow<'static, str>>, requested: u64) -> Result<()> {
    let (available, limit_source) = budget()?;
    if requested > available {
        return Err(ShrsError::MemoryLimit { what: what.into(), requested, available, limit_source });
    }
    Ok(())
}

/// Bytes for `count` f64 values, saturating instead of overflowing.
pub fn f64_bytes(count: u128) -> u64 {
    u64::try_from(count.saturating_mul(8)).unwrap_or(u64::MAX)
}

fn refuse(shown: &str) -> ShrsError {
    ShrsError::param(
        "SHRS_MAX_MEMORY",
        format!(
            "{shown} is not a size; write a whole or decimal number of bytes, optionally followed by K, M, G or T (powers of 1024, e.g. 512M, 1.5G, 2GiB, 1000000000), or unset it to use the available memory"
        ),
    )
}

/// Parse a size: a non-negative decimal number ("123", "1.5") and an optional unit K, M, G
/// or T (powers of 1024; "KB", "KiB" and lower case mean the same), or B for bytes.
/// Anything else, exponents and signs included, is refused.
pub fn parse_size(text: &str) -> Result<u64> {
    let trimmed = text.trim();
    let split = trimmed.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(trimmed.len());
    let (number, unit) = trimmed.split_at(split);
    let well_formed = number.bytes().any(|b| b.is_ascii_digit()) && number.bytes().filter(|&b| b == b'.').count() <= 1;
    let unit = unit.trim_start().to_ascii_uppercase();
    let scale: f64 = match unit.as_str() {
        "" | "B" => 1.0,
        "K" | "KB" | "KIB" => 1024.0,
        "M" | "MB" | "MIB" => 1024.0 * 1024.0,
        "G" | "GB" | "GIB" => 1024.0f64.powi(3),
        "T" | "TB" | "TIB" => 1024.0f64.powi(4),
        _ => return Err(refuse(&format!("{text:?}"))),
    };
    let number: f64 = match number.parse() {
        Ok(number) if well_formed => number,
        _ => return Err(refuse(&format!("{text:?}"))),
    };
    // Saturates: a limit beyond u64 bytes is no limit.
    Ok((number * scale) as u64)
}

fn mem_available() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_units() {
        assert_eq!(parse_size("1000"), Ok(1000));
        assert_eq!(parse_size("2K"), Ok(2048));
        assert_eq!(parse_size("1.5G"), Ok(1610612736));
        assert_eq!(parse_size("3 MiB"), Ok(3 * 1024 * 1024));
        assert_eq!(parse_size(" 512m "), Ok(512 * 1024 * 1024));
        assert_eq!(parse_size("2GB"), Ok(2 << 30));
        assert_eq!(parse_size("1T"), Ok(1 << 40));
        assert_eq!(parse_size("100B"), Ok(100));
        assert_eq!(parse_size("0"), Ok(0));
    }

    #[test]
    fn unreadable_sizes_are_refused_naming_the_variable() {
        for bad in ["1e9", "lots", "-5G", "", "  ", "5X", "1.2.3", ".", "G", "1 G B", "+5", "0x10", "inf", "NaN", "1,5G"] {
            match parse_size(bad) {
                Err(ShrsError::InvalidParameter { name: "SHRS_MAX_MEMORY", reason }) => {
                    assert!(reason.contains("512M"), "{bad:?}: {reason}")
                }
                other => panic!("{bad:?} gave {other:?}"),
            }
        }
    }
}
