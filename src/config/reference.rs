//! The config reference (docs/config-reference.md), generated from the config types: the
//! JSON Schema that `schemars` derives from them holds each key's doc comment, type,
//! default and allowed values, with serde's renames applied. `radarmoseve config
//! --reference` prints it; a test compares the committed page with it, so that a key
//! added, renamed or documented anew fails until the page is regenerated.

use super::Config;
use serde_json::Value;
use std::fmt::Write as _;

/// One key of the reference.
#[derive(Debug)]
pub struct Key {
    /// Dotted, as an override names it: `model.nneighbor`.
    pub name: String,
    pub kind: String,
    pub default: String,
    pub allowed: String,
    pub meaning: String,
    /// The numeric bounds the schema states: (bound, whether it is exclusive).
    pub min: Option<(f64, bool)>,
    pub max: Option<(f64, bool)>,
}

/// Every key of a config file, in the order the types declare them.
pub fn keys() -> Vec<Key> {
    let schema = serde_json::to_value(schemars::schema_for!(Config)).expect("a schema serialises");
    let mut out = Vec::new();
    walk(&schema, &schema, "", None, &mut out);
    out
}

/// The page.
pub fn markdown() -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Config reference\n");
    let _ = writeln!(
        out,
        "Every key of an experiment file, as `key: value` in its section or as a `section.key=value` override on the command line ([configs](configs.md) says how files and overrides combine). Generated from the config types by `radarmoseve config --reference`; `tests/docs.rs` fails when this page differs from what that prints. Values outside the allowed ones are refused with the key named.\n"
    );
    let _ = writeln!(out, "| key | type | default | allowed | meaning |");
    let _ = writeln!(out, "|---|---|---|---|---|");
    for k in keys() {
        let cell = |s: &str| s.replace('|', "\\|").replace('\n', " ");
        let _ = writeln!(
            out,
            "| `{}` | {} | {} | {} | {} |",
            k.name,
            cell(&k.kind),
            cell(&k.default),
            cell(&k.allowed),
            cell(&k.meaning)
        );
    }
    out
}

/// The schema `s` points to, following a `$ref` into the root's `$defs`.
fn resolve<'a>(root: &'a Value, s: &'a Value) -> &'a Value {
    match s.get("$ref").and_then(Value::as_str).and_then(|r| r.strip_prefix("#/$defs/")) {
        Some(name) => &root["$defs"][name],
        None => s,
    }
}

fn walk(root: &Value, schema: &Value, prefix: &str, default: Option<&Value>, out: &mut Vec<Key>) {
    let s = resolve(root, schema);
    let Some(properties) = s.get("properties").and_then(Value::as_object) else {
        out.push(leaf(root, schema, prefix, default));
        return;
    };
    for (name, property) in properties {
        let key = if prefix.is_empty() { name.clone() } else { format!("{prefix}.{name}") };
        // A property's default is on it, or on the section's default value.
        let own = property.get("default").or_else(|| default.and_then(|d| d.get(name)));
        walk(root, property, &key, own, out);
    }
}

fn leaf(root: &Value, schema: &Value, name: &str, default: Option<&Value>) -> Key {
    let s = resolve(root, schema);
    let meaning =
        schema.get("description").or_else(|| s.get("description")).and_then(Value::as_str).unwrap_or("").to_string();
    let (kind, allowed) = kind_and_allowed(s);
    let default = match default {
        None | Some(Value::Null) => "none".to_string(),
        Some(v) => format!("`{}`", serde_json::to_string(v).expect("a value serialises").replace('"', "")),
    };
    let bound = |inclusive: &str, exclusive: &str| {
        let at = |key: &str| s.get(key).and_then(Value::as_f64);
        at(exclusive).map(|v| (v, true)).or_else(|| at(inclusive).map(|v| (v, false)))
    };
    let (min, max) = (bound("minimum", "exclusiveMinimum"), bound("maximum", "exclusiveMaximum"));
    Key { name: name.to_string(), kind, default, allowed, meaning, min, max }
}

/// The type's name and its allowed values: an enum's names (with what each means), a
/// number's bounds, where the schema states them.
fn kind_and_allowed(s: &Value) -> (String, String) {
    if let Some(variants) = s.get("oneOf").or_else(|| s.get("anyOf")).and_then(Value::as_array) {
        let names: Vec<String> = variants
            .iter()
            .filter_map(|v| {
                let value = v.get("const").or_else(|| v.get("enum").and_then(|e| e.get(0)))?.as_str()?;
                Some(match v.get("description").and_then(Value::as_str) {
                    Some(d) => format!("`{value}`: {d}"),
                    None => format!("`{value}`"),
                })
            })
            .collect();
        return ("string".into(), names.join("; "));
    }
    if let Some(values) = s.get("enum").and_then(Value::as_array) {
        let names: Vec<String> = values.iter().filter_map(Value::as_str).map(|v| format!("`{v}`")).collect();
        return ("string".into(), names.join(", "));
    }
    let types: Vec<&str> = match s.get("type") {
        Some(Value::String(t)) => vec![t.as_str()],
        Some(Value::Array(ts)) => ts.iter().filter_map(Value::as_str).filter(|t| *t != "null").collect(),
        _ => vec!["any"],
    };
    let kind = if types == ["array"] {
        let item = s.get("items").and_then(|i| i.get("type")).and_then(Value::as_str).unwrap_or("any");
        match (s.get("minItems"), s.get("maxItems")) {
            (Some(a), Some(b)) if a == b => format!("list of {a} {item}s"),
            _ => format!("list of {item}s"),
        }
    } else {
        types.join(" or ")
    };
    let bound = |key: &str, word: &str| s.get(key).map(|v| format!("{word} {v}"));
    let bounds: Vec<String> =
        [bound("minimum", "≥"), bound("exclusiveMinimum", ">"), bound("maximum", "≤"), bound("exclusiveMaximum", "<")]
            .into_iter()
            .flatten()
            .collect();
    let allowed = if types == ["boolean"] { "`true`, `false`".to_string() } else { bounds.join(", ") };
    (kind, allowed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_an_override_can_name_is_in_the_reference_with_a_meaning() {
        let keys = keys();
        let names: std::collections::BTreeSet<&str> = keys.iter().map(|k| k.name.as_str()).collect();
        for key in crate::config::Config::keys() {
            assert!(names.contains(key.as_str()), "{key} is not in the reference");
        }
        for k in &keys {
            assert!(!k.meaning.is_empty(), "{} has no doc comment", k.name);
        }
        let nneighbor = keys.iter().find(|k| k.name == "model.nneighbor").unwrap();
        assert_eq!((nneighbor.kind.as_str(), nneighbor.default.as_str()), ("integer", "`16`"));
        assert_eq!(keys.iter().find(|k| k.name == "model.nblocks").unwrap().allowed, "≥ 1, ≤ 6");
        let head = keys.iter().find(|k| k.name == "model.eve_head").unwrap();
        assert!(head.allowed.contains("`regress`") && head.allowed.contains("`doppler_fit`"), "{head:?}");
    }

    /// The bounds the page states are the ones validation enforces: a value just past
    /// each is refused, with the key named.
    #[test]
    fn a_value_past_a_stated_bound_is_refused_with_its_key() {
        let mut checked = 0;
        for k in keys() {
            let step = if k.kind == "integer" || k.kind.contains("integer") { 1.0 } else { 1e-3 };
            let past = [
                k.min.map(|(v, ex)| if ex { v } else { v - step }),
                k.max.map(|(v, ex)| if ex { v } else { v + step }),
            ];
            for value in past.into_iter().flatten() {
                let text = if step == 1.0 { format!("{}", value as i64) } else { format!("{value}") };
                let err = match crate::config::Config::load(None, &[format!("{}={text}", k.name)]) {
                    Ok(_) => panic!("{} = {text} is past its stated bound ({}) and was accepted", k.name, k.allowed),
                    Err(e) => format!("{e:#}"),
                };
                let leaf = k.name.rsplit('.').next().unwrap();
                assert!(err.contains(leaf), "{} = {text}: the error does not name the key: {err}", k.name);
                checked += 1;
            }
        }
        assert!(checked >= 20, "only {checked} bounds checked");
    }
}
