//! The scenario parser with `--set` overrides: a TOML text, then override
//! lines after a `---` line. Any text gives a scenario or an error (with
//! its message), never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;
use teleop_scenarios::{Override, Scenario};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let (toml, sets) = text.split_once("\n---\n").unwrap_or((text, ""));
    let overrides: Vec<Override> = sets.lines().filter_map(|line| line.parse().ok()).collect();
    if let Err(error) = Scenario::from_toml_str(toml, Path::new("fuzz.toml"), &overrides) {
        assert!(!error.to_string().is_empty());
    }
});
