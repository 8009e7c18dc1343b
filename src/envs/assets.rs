//! Where the Gymnasium MJCF files live, and their sha256 check.
//!
//! Lookup order: `--assets DIR`, then `$ASAC_ASSETS`, then `.deps/assets` (the directory
//! `tools/setup.sh` fills: first relative to the working directory, then the checkout the binary
//! was built from).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};

#[derive(Debug, Clone)]
pub struct Assets {
    pub dir: PathBuf,
}

impl Assets {
    /// Resolve the assets directory (see the module docs).
    pub fn resolve(cli: Option<&Path>) -> Result<Self> {
        if let Some(d) = cli {
            return Self::at(d, "--assets");
        }
        if let Some(d) = std::env::var_os("ASAC_ASSETS") {
            return Self::at(Path::new(&d), "ASAC_ASSETS");
        }
        let local = PathBuf::from(".deps/assets");
        if local.is_dir() {
            return Ok(Self { dir: local });
        }
        let built = Path::new(env!("ASAC_DEPS_DIR")).join("assets");
        if built.is_dir() {
            return Ok(Self { dir: built });
        }
        bail!(
            "the Gymnasium MJCF assets were not found (.deps/assets): run tools/setup.sh, \
             or pass --assets DIR / set ASAC_ASSETS"
        )
    }

    fn at(d: &Path, how: &str) -> Result<Self> {
        if !d.is_dir() {
            bail!("assets directory '{}' (from {how}) does not exist", d.display());
        }
        Ok(Self { dir: d.to_path_buf() })
    }

    /// The path of `name`, after checking its sha256.
    pub fn verified(&self, name: &str, sha256: &str) -> Result<PathBuf> {
        let path = self.dir.join(name);
        let bytes = std::fs::read(&path).with_context(|| {
            format!(
                "asset '{}' is missing: run tools/setup.sh (or point --assets at gymnasium 1.4.0's assets)",
                path.display()
            )
        })?;
        let got = hex(&Sha256::digest(&bytes));
        if got != sha256 {
            bail!(
                "asset '{}' has sha256 {got}, expected {sha256} (gymnasium 1.4.0): re-run tools/setup.sh",
                path.display()
            );
        }
        Ok(path)
    }
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_and_mismatching_files_are_named() {
        let dir = std::env::temp_dir().join(format!("asac-assets-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("x.xml"), b"<mujoco/>").unwrap();
        let a = Assets::resolve(Some(&dir)).unwrap();
        let e = a.verified("nope.xml", "00").unwrap_err().to_string();
        assert!(e.contains("nope.xml") && e.contains("missing"), "{e}");
        let e = a.verified("x.xml", "00").unwrap_err().to_string();
        assert!(e.contains("x.xml") && e.contains("expected 00"), "{e}");
        let want = hex(&Sha256::digest(b"<mujoco/>"));
        assert_eq!(a.verified("x.xml", &want).unwrap(), dir.join("x.xml"));
        let e = Assets::resolve(Some(&dir.join("absent"))).unwrap_err().to_string();
        assert!(e.contains("does not exist"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
