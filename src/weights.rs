//! Checkpoints as safetensors with the reference's state_dict names, so that
//! `model.load_state_dict(safetensors.torch.load_file(f))` works on the reference model,
//! and conversion of the reference trainer's `.pth` files.

use crate::fsutil::replace_atomic;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use tch::nn::VarStore;
use tch::{Device, Tensor};

/// How many mismatches of each kind an error lists.
const SHOWN: usize = 8;

/// Writes every variable (parameters and buffers) atomically.
pub fn save(vs: &VarStore, path: &Path) -> Result<()> {
    let tensors: BTreeMap<String, Tensor> =
        vs.variables().into_iter().map(|(k, v)| (k, v.detach().to_device(Device::Cpu).contiguous())).collect();
    let named: Vec<(&String, &Tensor)> = tensors.iter().collect();
    replace_atomic(path, |tmp| {
        Tensor::write_safetensors(&named, tmp).with_context(|| format!("cannot write {}", tmp.display()))
    })
}

/// Loads `path` into `vs`, all or nothing: every key must be present with the same shape
/// and dtype, and the file may hold no others.
pub fn load(vs: &VarStore, path: &Path) -> Result<()> {
    load_as(vs, path, &path.display().to_string())
}

/// `load`, with errors naming `label` (the file the user gave) rather than `path`.
fn load_as(vs: &VarStore, path: &Path, label: &str) -> Result<()> {
    let found: BTreeMap<String, Tensor> =
        Tensor::read_safetensors(path).with_context(|| format!("cannot read weights {label}"))?.into_iter().collect();
    let expected = vs.variables();
    let (total, problems) = mismatches(&expected, &found);
    if total > 0 {
        bail!(
            "{label}: does not fit the configured model ({total} problems; nothing was loaded):\n  {}",
            problems.join("\n  ")
        );
    }
    // A model with a NaN or infinite weight predicts NaN: refused like a mismatch.
    let mut bad: Vec<&String> = expected
        .keys()
        .filter(|name| {
            let t = &found[*name];
            t.is_floating_point() && t.isfinite().logical_not().any().int64_value(&[]) == 1
        })
        .collect();
    bad.sort();
    if !bad.is_empty() {
        let shown: Vec<&str> = bad.iter().take(5).map(|n| n.as_str()).collect();
        bail!(
            "{label}: {} tensors hold NaN or infinite values, such as {}; nothing was loaded",
            bad.len(),
            shown.join(", ")
        );
    }
    tch::no_grad(|| {
        for (name, var) in &expected {
            let mut var = var.shallow_clone();
            var.copy_(&found[name]);
        }
    });
    Ok(())
}

/// The number of differences between the model's variables and a file's tensors, and
/// their description: the first few of each kind, with a count of the rest.
fn mismatches(
    expected: &std::collections::HashMap<String, Tensor>,
    found: &BTreeMap<String, Tensor>,
) -> (usize, Vec<String>) {
    let mut expected_keys: Vec<&String> = expected.keys().collect();
    expected_keys.sort();
    let missing: Vec<String> = expected_keys
        .iter()
        .filter(|k| !found.contains_key(**k))
        .map(|k| format!("missing key {k} {:?}", expected[*k].size()))
        .collect();
    let unexpected: Vec<String> = found
        .iter()
        .filter(|(k, _)| !expected.contains_key(*k))
        .map(|(k, t)| format!("unexpected key {k} {:?}", t.size()))
        .collect();
    let wrong: Vec<String> = expected_keys
        .iter()
        .filter_map(|k| {
            let (e, f) = (&expected[*k], found.get(*k)?);
            (e.size() != f.size() || e.kind() != f.kind()).then(|| {
                format!("{k}: model has {:?} {:?}, file has {:?} {:?}", e.kind(), e.size(), f.kind(), f.size())
            })
        })
        .collect();
    let total = missing.len() + unexpected.len() + wrong.len();
    let lines = [missing, unexpected, wrong]
        .into_iter()
        .flat_map(|group| {
            let extra = group.len().saturating_sub(SHOWN);
            let mut shown: Vec<String> = group.into_iter().take(SHOWN).collect();
            if extra > 0 {
                shown.push(format!("… and {extra} more like the above"));
            }
            shown
        })
        .collect();
    (total, lines)
}

const PTH_TO_SAFETENSORS: &str = r#"
import sys, zipfile
src, dst, bound = sys.argv[1], sys.argv[2], int(sys.argv[3])
# A torch.save file is a zip: what it unpacks to is bounded from its directory before
# anything is read (a small file can deflate to gigabytes).
if zipfile.is_zipfile(src):
    unpacked = sum(i.file_size for i in zipfile.ZipFile(src).infolist())
    if unpacked > bound:
        sys.exit(f"{src}: unpacks to {unpacked} bytes, above the {bound} bytes a checkpoint of this model can hold")
import torch
from safetensors.torch import save_file
obj = torch.load(src, map_location="cpu", weights_only=True)
epoch = None
if isinstance(obj, dict) and "model_state_dict" in obj:
    epoch, sd = obj.get("epoch"), obj["model_state_dict"]
elif isinstance(obj, dict):
    sd = obj
else:
    sys.exit(f"{src}: neither a state_dict nor a checkpoint dict (found {type(obj).__name__})")
bad = [k for k, v in sd.items() if not torch.is_tensor(v)]
if bad:
    sys.exit(f"{src}: entries that are not tensors: {bad[:5]}")
# DataParallel checkpoints prefix every key with "module.".
sd = {(k[7:] if k.startswith("module.") else k): v.detach().contiguous().clone() for k, v in sd.items()}
save_file(sd, dst)
print("" if epoch is None else epoch)
"#;

/// The most a reference checkpoint of a model with `bytes` of variables may unpack to: the
/// model, Adam's two moments and room for what else a training script saves, at least 64 MiB.
fn checkpoint_bound(bytes: usize) -> usize {
    (8 * bytes).max(64 << 20)
}

/// What `import_pth` found in the checkpoint.
#[derive(Debug)]
pub struct Imported {
    pub epoch: Option<i64>,
}

/// Converts a reference checkpoint (a `torch.save` of `{model_state_dict, optimizer_state_dict,
/// epoch}`, or a bare state_dict) into safetensors at `to`, after checking that it fits `vs`.
/// Refuses to replace an existing `to`.
pub fn import_pth(from: &Path, to: &Path, vs: &VarStore) -> Result<Imported> {
    if to.exists() {
        bail!("{} already exists; not overwriting it", to.display());
    }
    let mut epoch = None;
    let python = crate::python::Python::find();
    replace_atomic(to, |tmp| {
        // -I: no working folder, PYTHONPATH or user site on the module path.
        let out = Command::new(&python.program)
            .arg("-I")
            .arg("-c")
            .arg(PTH_TO_SAFETENSORS)
            .arg(from)
            .arg(tmp)
            .arg(checkpoint_bound(variable_bytes(vs)).to_string())
            .output()
            .with_context(|| format!("cannot run {} to read {}", python.program.display(), from.display()))?;
        if !out.status.success() {
            let why = String::from_utf8_lossy(&out.stderr);
            bail!("cannot convert {} with {}: {}", from.display(), python.describe(), why.trim());
        }
        epoch = String::from_utf8_lossy(&out.stdout).trim().parse().ok();
        load(vs, tmp).with_context(|| format!("{} (converted from {})", to.display(), from.display()))
    })?;
    Ok(Imported { epoch })
}

/// The bytes of all the variables of `vs`.
fn variable_bytes(vs: &VarStore) -> usize {
    vs.variables().values().map(|t| t.numel() * t.kind().elt_size_in_bytes()).sum()
}
