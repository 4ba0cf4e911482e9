//! A command's output folder (`--out`, `--plot`), created once with what it is for, and the files a
//! command writes (in it, or where a flag says): each written whole, its path in every error.

use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// A file or folder that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The folder could not be created.
    #[error("creating {what} {path}: {source}")]
    Create {
        /// What names the folder (`--out`).
        what: String,
        /// The folder.
        path: PathBuf,
        /// The file system's error.
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The file system's error.
        source: std::io::Error,
    },
    /// A value could not be written as JSON.
    #[error("writing {path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// serde_json's error.
        source: serde_json::Error,
    },
}

/// The result of writing into an [`OutDir`].
pub type Result<T = ()> = std::result::Result<T, Error>;

/// An output folder that exists.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutDir {
    path: PathBuf,
}

impl OutDir {
    /// Creates `path` and its parents; `what` names it in the error (the flag that gave it, `--out`).
    pub fn create(path: &Path, what: &str) -> Result<Self> {
        std::fs::create_dir_all(path).map_err(|source| Error::Create {
            what: what.to_owned(),
            path: path.to_path_buf(),
            source,
        })?;
        Ok(OutDir { path: path.to_path_buf() })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `name` in the folder.
    pub fn join(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Writes `text` into the file `name`.
    pub fn write(&self, name: &str, text: impl AsRef<[u8]>) -> Result {
        write(&self.join(name), text)
    }

    /// Writes `value` as pretty JSON (and a final newline) into the file `name`.
    pub fn json(&self, name: &str, value: &impl Serialize) -> Result {
        json(&self.join(name), value)
    }

    /// Writes the file `name` through `write`, buffered.
    pub fn stream(&self, name: &str, write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result {
        stream(&self.join(name), write)
    }
}

/// Writes `text` into the file at `path` (a flag's file, `--json FILE`).
pub fn write(path: &Path, text: impl AsRef<[u8]>) -> Result {
    std::fs::write(path, text).map_err(|source| Error::Write { path: path.to_path_buf(), source })
}

/// Writes `value` as pretty JSON (and a final newline) into the file at `path`.
pub fn json(path: &Path, value: &impl Serialize) -> Result {
    let text =
        serde_json::to_string_pretty(value).map_err(|source| Error::Json { path: path.to_path_buf(), source })?;
    write(path, text + "\n")
}

/// Writes the file at `path` (a flag's file, `--csv FILE`) through `write`, buffered.
pub fn stream(path: &Path, write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result {
    let written = std::fs::File::create(path).and_then(|f| {
        let mut w = std::io::BufWriter::new(f);
        write(&mut w).and_then(|()| w.flush())
    });
    written.map_err(|source| Error::Write { path: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_whole_files_and_names_the_path_that_failed() {
        let root = std::env::temp_dir().join(format!("genepi-out-{}", std::process::id()));
        let out = OutDir::create(&root.join("a/b"), "--out").unwrap();
        out.write("t.md", "text").unwrap();
        out.json("v.json", &serde_json::json!({"k": 1})).unwrap();
        out.stream("s.csv", |w| writeln!(w, "x,y")).unwrap();
        assert_eq!(std::fs::read_to_string(out.join("t.md")).unwrap(), "text");
        assert_eq!(std::fs::read_to_string(out.join("v.json")).unwrap(), "{\n  \"k\": 1\n}\n");
        assert_eq!(std::fs::read_to_string(out.join("s.csv")).unwrap(), "x,y\n");
        // A file where the folder should be, and a folder where a file should be.
        let e = OutDir::create(&out.join("t.md"), "--plot").unwrap_err().to_string();
        assert!(e.starts_with("creating --plot ") && e.contains("t.md"), "{e}");
        std::fs::create_dir_all(out.join("d")).unwrap();
        let e = out.write("d", "x").unwrap_err().to_string();
        assert!(e.starts_with("writing ") && e.contains("a/b/d"), "{e}");
        let e = out.stream("d", |w| writeln!(w, "x")).unwrap_err().to_string();
        assert!(e.starts_with("writing ") && e.contains("a/b/d"), "{e}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
