//! Reading a config file: a size and nesting guard before the YAML parser sees it, the
//! authors' Hydra files, the overrides, and errors that name the file and the key.

use super::hydra;
use super::overrides::apply_overrides;
use super::Config;
use anyhow::{bail, Context, Result};
use std::path::Path;

impl Config {
    /// Reads `path` (or the defaults when `None`), applies `key=value` overrides in order
    /// and validates the result.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Config> {
        let origin = path.map_or("<defaults>".to_string(), |p| p.display().to_string());
        let text = match path {
            Some(p) => std::fs::read_to_string(p).with_context(|| format!("cannot read config file {origin}"))?,
            None => String::new(),
        };
        check_size(&origin, &text)?;
        let text = if text.trim().is_empty() { "{}" } else { text.as_str() };
        let origin =
            if overrides.is_empty() { origin } else { format!("{origin} with overrides `{}`", overrides.join(" ")) };
        // A syntax error (an unclosed `[`) is reported as one, with its line, before any
        // key is looked at.
        let mut doc: serde_yaml::Value =
            serde_yaml::from_str(text).with_context(|| format!("{origin}: not valid YAML"))?;
        let device_given = overrides.iter().any(|o| o.trim_start().starts_with("device="));
        let authors = hydra::translate(&mut doc, path.and_then(Path::parent), &origin, device_given)?;
        if !authors.is_empty() {
            // The file once, then one short line per key: the overrides are not repeated.
            eprintln!(
                "{}: the authors' Hydra config, read as:",
                path.map_or("<defaults>".into(), |p| p.display().to_string())
            );
        }
        for line in &authors {
            eprintln!("  {line}");
        }
        let cfg: Config = if overrides.is_empty() && authors.is_empty() {
            // Straight from the text, so that errors carry the file's line numbers.
            let de = serde_yaml::Deserializer::from_str(text);
            serde_path_to_error::deserialize(de).map_err(|e| describe(&origin, e))?
        } else {
            apply_overrides(&mut doc, overrides)?;
            serde_path_to_error::deserialize(doc).map_err(|e| describe(&origin, e))?
        };
        cfg.validate().with_context(|| format!("{origin}: invalid config"))?;
        Ok(cfg)
    }
}

/// Largest config file read, and deepest nesting of `[` / `{` or of indentation: far above
/// any real experiment, far below what makes the YAML parser take minutes.
const MAX_CONFIG_BYTES: usize = 1 << 20;
const MAX_CONFIG_DEPTH: usize = 64;

fn check_size(origin: &str, text: &str) -> Result<()> {
    if text.len() > MAX_CONFIG_BYTES {
        bail!("{origin}: {} bytes; a config file is at most {MAX_CONFIG_BYTES} bytes", text.len());
    }
    let (mut depth, mut deepest) = (0usize, 0usize);
    for c in text.chars() {
        match c {
            '[' | '{' => depth += 1,
            ']' | '}' => depth = depth.saturating_sub(1),
            _ => {}
        }
        deepest = deepest.max(depth);
    }
    let indent = text.lines().map(|l| l.len() - l.trim_start().len()).max().unwrap_or(0);
    if deepest > MAX_CONFIG_DEPTH || indent > 2 * MAX_CONFIG_DEPTH {
        bail!("{origin}: nested deeper than {MAX_CONFIG_DEPTH} levels; not an experiment config");
    }
    Ok(())
}

/// "file: key `model.nneighbor`: invalid type …": every error names the file and the key.
fn describe<E: std::fmt::Display>(origin: &str, e: serde_path_to_error::Error<E>) -> anyhow::Error {
    let key = e.path().to_string();
    let inner = e.into_inner().to_string();
    // serde_yaml sometimes names the path itself.
    let inner = inner.strip_prefix(&format!("{key}: ")).map(str::to_string).unwrap_or(inner);
    let hint = if inner.contains("unknown field") { " (configs/paper.yaml lists every key)" } else { "" };
    if key == "." || key.is_empty() {
        anyhow::anyhow!("{origin}: {inner}{hint}")
    } else {
        anyhow::anyhow!("{origin}: key `{key}`: {inner}{hint}")
    }
}
