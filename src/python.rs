//! The Python interpreter that reads pickled `.pth` checkpoints and assembles the exported
//! TorchScript files, found when the program runs: a binary copied to another machine, or
//! a checkout that was moved, must not go looking for the folder it was built in.

use std::path::{Path, PathBuf};

/// Where the interpreter came from, in the order they are tried.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// `RADARMOSEVE_PYTHON`.
    Environment,
    /// The `.venv` of the checkout that holds the running binary (`make` installs it).
    Checkout(PathBuf),
    /// `python3` from `PATH`.
    Path,
}

#[derive(Debug, Clone)]
pub struct Python {
    pub program: PathBuf,
    pub origin: Origin,
}

impl Python {
    /// `RADARMOSEVE_PYTHON`, else the `.venv/bin/python` of the checkout around the
    /// running binary where it has one, else `python3`.
    pub fn find() -> Python {
        if let Some(p) = std::env::var_os("RADARMOSEVE_PYTHON").filter(|p| !p.is_empty()) {
            return Python { program: p.into(), origin: Origin::Environment };
        }
        let exe = std::env::current_exe().ok().and_then(|e| e.canonicalize().ok());
        match exe.as_deref().and_then(checkout_of) {
            Some(root) => Python { program: root.join(VENV_PYTHON), origin: Origin::Checkout(root) },
            None => Python { program: "python3".into(), origin: Origin::Path },
        }
    }

    /// The interpreter and why it was chosen, as `info` says it.
    pub fn describe(&self) -> String {
        let why = match &self.origin {
            Origin::Environment => "from RADARMOSEVE_PYTHON".to_string(),
            Origin::Checkout(root) => format!("the .venv of the checkout {} that holds this binary", root.display()),
            Origin::Path => "python3 from PATH (no RADARMOSEVE_PYTHON, and no .venv beside this binary)".to_string(),
        };
        format!("{} ({why})", self.program.display())
    }
}

const VENV_PYTHON: &str = ".venv/bin/python";

/// The nearest folder above `exe` that is this project's checkout (its `Cargo.toml` names
/// the package) and has the `.venv` interpreter.
fn checkout_of(exe: &Path) -> Option<PathBuf> {
    exe.ancestors().skip(1).find_map(|dir| {
        let manifest = std::fs::read_to_string(dir.join("Cargo.toml")).ok()?;
        let ours = manifest.lines().any(|l| l.trim() == concat!("name = \"", env!("CARGO_PKG_NAME"), "\""));
        (ours && dir.join(VENV_PYTHON).exists()).then(|| dir.to_path_buf())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkout_is_the_folder_whose_manifest_names_the_package_and_has_the_venv() {
        let root = std::env::temp_dir().join(format!("radarmoseve-python-{}", std::process::id()));
        let exe = root.join("target/release/radarmoseve");
        std::fs::create_dir_all(exe.parent().unwrap()).unwrap();
        assert_eq!(checkout_of(&exe), None, "no manifest");
        std::fs::write(root.join("Cargo.toml"), "[package]\nname = \"other\"\n").unwrap();
        std::fs::create_dir_all(root.join(".venv/bin")).unwrap();
        std::fs::write(root.join(VENV_PYTHON), "").unwrap();
        assert_eq!(checkout_of(&exe), None, "another package's checkout");
        std::fs::write(root.join("Cargo.toml"), "[package]\nname = \"radarmoseve\"\n").unwrap();
        assert_eq!(checkout_of(&exe), Some(root.clone()));
        std::fs::remove_file(root.join(VENV_PYTHON)).unwrap();
        assert_eq!(checkout_of(&exe), None, "a checkout without its .venv");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
