//! Paths that a data file names stay inside the folder they are relative to: the file is
//! untrusted input, and an absolute or `../` path would read any file on the machine.

use std::path::{Component, Path, PathBuf};

/// `dir` joined with `name`, or why `name` leads outside `dir` (a phrase that reads before the
/// folder: "climbs out (`..`) of").
pub fn join_inside(dir: &Path, name: &str) -> Result<PathBuf, &'static str> {
    let rel = Path::new(name);
    let mut plain = false;
    for c in rel.components() {
        match c {
            Component::Normal(_) => plain = true,
            Component::CurDir => {}
            Component::ParentDir => return Err("climbs out (`..`) of"),
            Component::RootDir | Component::Prefix(_) => {
                return Err("is an absolute path, not a file in");
            }
        }
    }
    if !plain {
        return Err("names no file in");
    }
    let joined = dir.join(rel);
    // A link inside the folder may still lead out of it; a file that is not there yet is
    // reported by whoever opens it.
    if let (Ok(real), Ok(root)) = (joined.canonicalize(), dir.canonicalize())
        && !real.starts_with(&root)
    {
        return Err("leads through a symbolic link out of");
    }
    Ok(joined)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_relative_names_stay_and_the_rest_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(
            join_inside(dir.path(), "a/./b.jpg").unwrap(),
            dir.path().join("a/./b.jpg")
        );
        assert_eq!(
            join_inside(dir.path(), "../x.jpg"),
            Err("climbs out (`..`) of")
        );
        assert_eq!(
            join_inside(dir.path(), "a/../../x.jpg"),
            Err("climbs out (`..`) of")
        );
        assert_eq!(
            join_inside(dir.path(), "/etc/passwd"),
            Err("is an absolute path, not a file in")
        );
        assert_eq!(join_inside(dir.path(), ""), Err("names no file in"));
        assert_eq!(join_inside(dir.path(), "./"), Err("names no file in"));
    }

    #[cfg(unix)]
    #[test]
    fn a_link_leading_out_is_refused() {
        let outside = tempfile::tempdir().unwrap();
        std::fs::write(outside.path().join("secret.jpg"), b"x").unwrap();
        let dir = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink(outside.path(), dir.path().join("out")).unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        std::fs::write(dir.path().join("sub/in.jpg"), b"x").unwrap();
        std::os::unix::fs::symlink(dir.path().join("sub"), dir.path().join("alias")).unwrap();
        assert_eq!(
            join_inside(dir.path(), "out/secret.jpg"),
            Err("leads through a symbolic link out of")
        );
        assert!(
            join_inside(dir.path(), "alias/in.jpg").is_ok(),
            "a link that stays inside is fine"
        );
    }
}
