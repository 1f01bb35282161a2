//! The input-size rule every `--imgsz`-like flag shares: a positive multiple of 32 (the model's
//! largest stride), checked before any work starts so a bad size fails at once.

/// `size` as given to `flag`, or an error naming both.
pub(crate) fn check(flag: &str, size: usize) -> anyhow::Result<()> {
    anyhow::ensure!(
        size > 0 && size.is_multiple_of(32),
        "{flag} {size}: must be a positive multiple of 32 (the largest stride)"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn sizes_off_the_stride_are_refused_naming_the_flag() {
        assert!(super::check("--imgsz", 320).is_ok());
        for bad in [0, 100, 31] {
            let err = super::check("--serve-imgsz", bad).unwrap_err().to_string();
            assert_eq!(
                err,
                format!(
                    "--serve-imgsz {bad}: must be a positive multiple of 32 (the largest stride)"
                )
            );
        }
    }
}
