//! Counts and sizes as flags take them: zero or a negative number is an error naming the flag
//! (clap adds it), never clamped to 1 behind the user's back.

/// A whole number of at least 1.
pub fn positive(s: &str) -> Result<usize, String> {
    match s.trim().parse::<i128>() {
        Ok(v) if v >= 1 && v <= usize::MAX as i128 => Ok(v as usize),
        Ok(v) => Err(format!("must be at least 1, got {v}")),
        Err(_) => Err(format!("`{s}` is not a whole number")),
    }
}

/// A whole number of at least 1, as `u64`.
pub fn positive_u64(s: &str) -> Result<u64, String> {
    positive(s).map(|v| v as u64)
}

/// A whole number of at least 1, as `u32`.
pub fn positive_u32(s: &str) -> Result<u32, String> {
    let v = positive(s)?;
    u32::try_from(v).map_err(|_| format!("must be at most {}, got {v}", u32::MAX))
}

/// A memory size: `8G`, `512M`, `1.5T` or bytes (powers of 1024).
pub fn memory(s: &str) -> Result<u64, String> {
    dha_proto::memory::parse_bytes(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_and_negatives_are_refused() {
        assert_eq!(positive("3"), Ok(3));
        assert!(positive("0").unwrap_err().contains("at least 1, got 0"));
        assert!(positive("-2").unwrap_err().contains("got -2"));
        assert!(positive("two").is_err());
        assert!(positive_u32("5000000000").is_err());
        assert_eq!(memory("2G"), Ok(2 << 30));
        assert!(memory("0").is_err());
    }
}
