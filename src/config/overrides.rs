//! Hydra-style `key.sub=value` overrides applied to the YAML tree before it is typed.

use anyhow::{bail, Context, Result};

/// The top-level keys that the `eve` and `mos` sections may set for their stage alone.
const STAGE_KEYS: [&str; 4] = ["epoch", "step_size", "learning_rate", "batch_size"];

/// Applies the overrides in order. An override of a top-level key that a stage section of
/// the file shadows (`epoch=2` where the file sets `eve.epoch: 10`) is applied to that
/// stage too, unless the stage's own key is overridden as well: a user who types
/// `epoch=2` means two epochs, and would otherwise see the stages keep theirs silently.
pub(super) fn apply_overrides(doc: &mut serde_yaml::Value, overrides: &[String]) -> Result<()> {
    let keys: Vec<&str> = overrides.iter().filter_map(|o| o.split_once('=').map(|(k, _)| k.trim())).collect();
    for spec in overrides {
        apply_override(doc, spec)?;
        let Some((key, value)) = spec.split_once('=') else { continue };
        let key = key.trim();
        if !STAGE_KEYS.contains(&key) {
            continue;
        }
        for stage in ["eve", "mos"] {
            let shadowed = doc.get(stage).and_then(|s| s.get(key)).is_some();
            let own = format!("{stage}.{key}");
            if shadowed && !keys.contains(&own.as_str()) {
                apply_override(doc, &format!("{own}={value}"))?;
            }
        }
    }
    Ok(())
}

/// Sets `a.b.c=value` in the YAML tree, creating mappings on the way. The value is parsed
/// as YAML, so `8`, `1e-3`, `true` and `[1, 2]` get their natural types.
fn apply_override(doc: &mut serde_yaml::Value, spec: &str) -> Result<()> {
    let (key, raw) =
        spec.split_once('=').with_context(|| format!("override `{spec}`: expected key=value, e.g. batch_size=8"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        bail!("override `{spec}`: empty key segment");
    }
    let value: serde_yaml::Value =
        serde_yaml::from_str(raw).with_context(|| format!("override `{spec}`: value is not valid YAML"))?;
    let mut node = doc;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let map = node
            .as_mapping_mut()
            .with_context(|| format!("override `{spec}`: `{}` is not a section", parts[..i].join(".")))?;
        let k = serde_yaml::Value::String((*part).to_string());
        if i + 1 == parts.len() {
            map.insert(k, value);
            return Ok(());
        }
        node = map.entry(k).or_insert_with(|| serde_yaml::Value::Mapping(Default::default()));
    }
    unreachable!("a key has at least one segment")
}

#[cfg(test)]
mod tests {
    use super::apply_override;
    use serde_yaml::Value;

    fn doc(text: &str) -> Value {
        serde_yaml::from_str(text).unwrap()
    }

    #[test]
    fn an_override_sets_a_nested_key_with_its_yaml_type() {
        let mut d = doc("model:\n  nblocks: 2\n");
        apply_override(&mut d, "model.transformer_dim=128").unwrap();
        apply_override(&mut d, "learning_rate=1e-3").unwrap();
        apply_override(&mut d, "train.class_weights=[1, 3]").unwrap();
        assert_eq!(d["model"]["transformer_dim"], Value::from(128));
        assert_eq!(d["model"]["nblocks"], Value::from(2), "siblings are kept");
        assert_eq!(d["learning_rate"].as_f64(), Some(1e-3));
        assert_eq!(d["train"]["class_weights"][1], Value::from(3), "missing sections are created");
    }

    #[test]
    fn a_later_override_wins_and_the_value_may_hold_an_equals_sign() {
        let mut d = doc("{}");
        apply_override(&mut d, "experiment=a").unwrap();
        apply_override(&mut d, "experiment=b=c").unwrap();
        assert_eq!(d["experiment"], Value::from("b=c"));
    }

    #[test]
    fn malformed_overrides_are_refused_with_the_override_named() {
        let mut d = doc("seed: 1\n");
        let err = |spec: &str, d: &mut Value| format!("{:#}", apply_override(d, spec).unwrap_err());
        assert!(err("batch_size", &mut d).contains("expected key=value"));
        assert!(err("model..k=1", &mut d).contains("empty key segment"));
        assert!(err("seed.x=1", &mut d).contains("`seed` is not a section"));
        assert!(err("seed=[1", &mut d).contains("`seed=[1`: value is not valid YAML"));
    }
}
