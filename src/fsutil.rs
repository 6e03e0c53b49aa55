//! Writing files so that a crash or Ctrl-C never leaves a half-written one behind.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The temporary sibling that `path` is written to before the rename.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp{}", std::process::id()));
    path.with_file_name(name)
}

/// Writes through `write` into a temporary sibling, then renames it over `path`.
pub fn replace_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let tmp = temp_path(path);
    let result = injected_failure(path).and_then(|()| write(&tmp)).and_then(|()| {
        std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Test hook, built only with the `fault-injection` feature: `RADARMOSEVE_FAIL_WRITE=N`
/// makes the N-th atomic file write of the process fail as a full disk would, so that
/// tests can interrupt a save at each of its writes.
#[cfg(feature = "fault-injection")]
fn injected_failure(path: &Path) -> Result<()> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static WRITES: AtomicUsize = AtomicUsize::new(0);
    let Some(n) = std::env::var("RADARMOSEVE_FAIL_WRITE").ok().and_then(|v| v.parse::<usize>().ok()) else {
        return Ok(());
    };
    if WRITES.fetch_add(1, Ordering::SeqCst) + 1 == n {
        anyhow::bail!("cannot write {}: injected failure (RADARMOSEVE_FAIL_WRITE={n})", path.display());
    }
    Ok(())
}

/// Without the test hook no environment variable can make a write fail.
#[cfg(not(feature = "fault-injection"))]
fn injected_failure(_path: &Path) -> Result<()> {
    Ok(())
}

pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    replace_atomic(path, |tmp| std::fs::write(tmp, bytes).with_context(|| format!("cannot write {}", tmp.display())))
}

/// Assembles a folder through `fill` in a temporary sibling, then renames it to `dst`, so
/// a crash never leaves a half-written folder. An existing `dst` is refused, or swapped
/// out and removed when `replace`. A failed `fill` removes the temporary.
pub fn write_dir_atomic(dst: &Path, replace: bool, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    if !replace {
        ensure_new(dst)?;
    }
    let tmp = temp_path(dst);
    let _ = std::fs::remove_dir_all(&tmp);
    let result = std::fs::create_dir_all(&tmp)
        .with_context(|| format!("cannot create {}", tmp.display()))
        // The folder is named whatever the cause (a full disk's error names no path).
        .and_then(|()| fill(&tmp).with_context(|| format!("cannot write {}", dst.display())))
        .and_then(|()| swap_in(&tmp, dst));
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// Refuses a name that is to become one folder (an experiment, a study, a variant) but
/// would climb out of its parent or nest: empty, `.`, `..`, or holding a separator.
pub fn ensure_folder_name(name: &str) -> Result<()> {
    if name.is_empty() || name == "." || name == ".." || name.contains(['/', '\\', '\0']) {
        anyhow::bail!("`{name}` must be one folder name, without `/`, `\\` or `..`");
    }
    Ok(())
}

/// Refuses an output folder that exists already.
pub fn ensure_new(dst: &Path) -> Result<()> {
    if dst.exists() {
        anyhow::bail!("{} already exists; choose a new folder (nothing was written)", dst.display());
    }
    Ok(())
}

/// Renames `tmp` to `dst`, moving an existing `dst` aside first and removing it after.
fn swap_in(tmp: &Path, dst: &Path) -> Result<()> {
    let old = dst.exists().then(|| {
        let mut name = dst.file_name().unwrap_or_default().to_os_string();
        name.push(format!(".old{}", std::process::id()));
        dst.with_file_name(name)
    });
    if let Some(old) = &old {
        std::fs::rename(dst, old).with_context(|| format!("cannot move {} aside", dst.display()))?;
    }
    std::fs::rename(tmp, dst).with_context(|| format!("cannot move {} to {}", tmp.display(), dst.display()))?;
    if let Some(old) = &old {
        std::fs::remove_dir_all(old).with_context(|| format!("cannot remove {}", old.display()))?;
    }
    Ok(())
}

/// `path` made absolute with every symbolic link resolved, also where its last parts do
/// not exist yet: the deepest existing ancestor is resolved and the rest appended.
pub fn resolved(path: &Path) -> Result<PathBuf> {
    let abs = std::path::absolute(path).with_context(|| format!("cannot resolve {}", path.display()))?;
    let mut existing = abs.as_path();
    let mut rest = Vec::new();
    while !existing.exists() {
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                existing = parent;
            }
            _ => break,
        }
    }
    let mut out = existing.canonicalize().with_context(|| format!("cannot resolve {}", existing.display()))?;
    out.extend(rest.iter().rev());
    Ok(out)
}

/// Refuses an output folder inside the source, after following symbolic links on both.
pub fn ensure_outside(out: &Path, src: &Path, command: &str) -> Result<()> {
    if resolved(out)?.starts_with(resolved(src)?) {
        anyhow::bail!(
            "{} is inside the source {} (after following links): {command} never writes into the source",
            out.display(),
            src.display()
        );
    }
    Ok(())
}

/// Refuses an output folder that is inside, equal to, or holds the dataset `data` (after
/// following links): a run or an export writes and clears folders of its own.
pub fn ensure_apart_from_data(out: &Path, data: &Path, what: &str) -> Result<()> {
    let (o, d) = (resolved(out)?, resolved(data)?);
    if o.starts_with(&d) || d.starts_with(&o) {
        anyhow::bail!(
            "{} and the dataset {} overlap (after following links): {what} never writes into a dataset or a folder holding one",
            out.display(),
            data.display()
        );
    }
    Ok(())
}

/// Refuses an output folder that is, or is inside, any dataset (a folder that holds
/// `train.txt` and `points/`), after following links: neither a new dataset nor a run's
/// files are ever written into one.
pub fn ensure_outside_datasets(out: &Path, what: &str) -> Result<()> {
    let o = resolved(out)?;
    if let Some(d) = o.ancestors().find(|d| d.join("train.txt").is_file() && d.join("points").is_dir()) {
        anyhow::bail!(
            "{} is inside the dataset {} (after following links): {what} never writes into a dataset",
            out.display(),
            d.display()
        );
    }
    Ok(())
}

/// Removes `NAME.tmpPID` and `NAME.oldPID` entries in `dir` left by processes that no
/// longer run (a kill between writing and renaming). Best effort: errors are ignored.
pub fn sweep_stale(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = stale_pid(&name) else { continue };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let path = entry.path();
            let removed = if path.is_dir() { std::fs::remove_dir_all(&path) } else { std::fs::remove_file(&path) };
            if removed.is_ok() {
                eprintln!("removed {} (left by process {pid}, which has ended)", path.display());
            }
        }
    }
}

/// The process number of a temporary name `NAME.tmpPID` or `NAME.oldPID`.
fn stale_pid(name: &str) -> Option<u32> {
    let (_, tail) = name.rsplit_once('.')?;
    let digits = tail.strip_prefix("tmp").or_else(|| tail.strip_prefix("old"))?;
    digits.parse().ok()
}

/// A content hash of a file (64-bit FNV-1a, hex): enough to tell which write a checkpoint
/// came from, not a defence against tampering.
pub fn content_hash(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(bytes_hash(&bytes))
}

/// The FNV-1a hash of `bytes`, as 16 hex digits.
pub fn bytes_hash(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h = (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("radarmoseve-fsutil-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_failed_folder_write_leaves_neither_the_folder_nor_its_temporary() {
        let dir = scratch("failed");
        let dst = dir.join("out");
        let r = write_dir_atomic(&dst, false, |tmp| {
            std::fs::write(tmp.join("half"), "x")?;
            anyhow::bail!("disk full")
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "nothing is left in {}", dir.display());
    }

    #[test]
    fn a_folder_is_replaced_only_when_asked() {
        let dir = scratch("replace");
        let dst = dir.join("out");
        write_dir_atomic(&dst, false, |tmp| Ok(std::fs::write(tmp.join("a"), "1")?)).unwrap();
        let again = write_dir_atomic(&dst, false, |tmp| Ok(std::fs::write(tmp.join("b"), "2")?));
        assert!(format!("{:#}", again.unwrap_err()).contains("already exists"));
        assert!(dst.join("a").exists() && !dst.join("b").exists());
        write_dir_atomic(&dst, true, |tmp| Ok(std::fs::write(tmp.join("b"), "2")?)).unwrap();
        assert!(!dst.join("a").exists() && dst.join("b").exists());
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "no temporary or old copy is left");
    }

    #[test]
    fn resolving_follows_links_through_parts_that_do_not_exist_yet() {
        let dir = scratch("links");
        std::fs::create_dir_all(dir.join("data/inner")).unwrap();
        std::os::unix::fs::symlink(dir.join("data/inner"), dir.join("link")).unwrap();
        let out = resolved(&dir.join("link/new/sub")).unwrap();
        assert_eq!(out, dir.canonicalize().unwrap().join("data/inner/new/sub"));
        assert!(ensure_outside(&dir.join("link/new"), &dir.join("data"), "convert").is_err());
        assert!(ensure_outside(&dir.join("elsewhere"), &dir.join("data"), "convert").is_ok());
    }
}
