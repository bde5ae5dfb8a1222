//! Memory budgeting: every large allocation is estimated and checked before it is made.
//!
//! The budget is `SHRS_MAX_MEMORY` when set (bytes, or with a K/M/G/T suffix, powers of
//! 1024), otherwise the kernel's `MemAvailable`. When neither can be read no limit applies.

use crate::error::{Result, ShrsError};

/// The number of bytes shrs may use, and where that figure came from.
pub fn budget() -> (u64, &'static str) {
    if let Ok(text) = std::env::var("SHRS_MAX_MEMORY") {
        if let Some(bytes) = parse_size(&text) {
            return (bytes, "limit set by SHRS_MAX_MEMORY");
        }
    }
    match mem_available() {
        Some(bytes) => (bytes, "available system memory"),
        None => (u64::MAX, "no limit known"),
    }
}

/// Refuse `what` if it needs more than the budget.
pub fn check(what: impl Into<std::borrow::Cow<'static, str>>, requested: u64) -> Result<()> {
    let (available, limit_source) = budget();
    if requested > available {
        return Err(ShrsError::MemoryLimit { what: what.into(), requested, available, limit_source });
    }
    Ok(())
}

/// Bytes for `count` f64 values, saturating instead of overflowing.
pub fn f64_bytes(count: u128) -> u64 {
    u64::try_from(count.saturating_mul(8)).unwrap_or(u64::MAX)
}

/// Parse "123", "64K", "512M", "2G", "1.5GiB", "3T" into bytes.
pub fn parse_size(text: &str) -> Option<u64> {
    let text = text.trim();
    let split = text.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let number: f64 = number.parse().ok()?;
    let scale: f64 = match unit.trim().to_ascii_uppercase().trim_end_matches("IB").trim_end_matches('B') {
        "" => 1.0,
        "K" => 1024.0,
        "M" => 1024.0 * 1024.0,
        "G" => 1024.0 * 1024.0 * 1024.0,
        "T" => 1024.0f64.powi(4),
        _ => return None,
    };
    let bytes = number * scale;
    (bytes.is_finite() && bytes >= 0.0).then_some(bytes as u64)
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
        assert_eq!(parse_size("1000"), Some(1000));
        assert_eq!(parse_size("2K"), Some(2048));
        assert_eq!(parse_size("1.5G"), Some(1610612736));
        assert_eq!(parse_size("3 MiB"), Some(3 * 1024 * 1024));
        assert_eq!(parse_size("lots"), None);
        assert_eq!(parse_size("5X"), None);
    }
}
