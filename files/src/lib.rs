//! Reading the files a user names (scenarios, campaigns, event scripts):
//! regular files only, at most `MAX_FILE_BYTES`, UTF-8 with the position of
//! the first bad byte. `visync run /dev/zero` must end in an error, not
//! read until memory runs out; a FIFO must not block.

use std::io::Read;
use std::path::Path;
use visync_core::scenario::{clip, decode_utf8, MAX_ECHO, MAX_FILE_BYTES};
use visync_core::ScenarioError;

/// The text of the file at `path`, or an error naming it and why not.
pub fn read_text(path: &Path) -> Result<String, ScenarioError> {
    let file = path.display().to_string();
    let err = |reason: String| ScenarioError {
        file: clip(&file, 4 * MAX_ECHO),
        field: "(file)".into(),
        value: clip(&file, MAX_ECHO),
        reason,
    };
    // Before opening: opening a FIFO blocks until a writer appears.
    let meta = std::fs::metadata(path).map_err(|e| err(format!("cannot read: {e}")))?;
    if !meta.is_file() {
        return Err(err(format!(
            "not a regular file ({})",
            file_kind(&meta.file_type())
        )));
    }
    let too_large = |n: u64| {
        err(format!(
            "{n} bytes: larger than the {MAX_FILE_BYTES} bytes ({} MiB) a file may have",
            MAX_FILE_BYTES >> 20
        ))
    };
    if meta.len() > MAX_FILE_BYTES {
        return Err(too_large(meta.len()));
    }
    let f = std::fs::File::open(path).map_err(|e| err(format!("cannot read: {e}")))?;
    let mut bytes = Vec::new();
    // The cap holds even if the file grows between the check and the read.
    f.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| err(format!("cannot read: {e}")))?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(too_large(bytes.len() as u64));
    }
    decode_utf8(&bytes, &file).map(str::to_owned)
}

fn file_kind(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_and_directories_are_refused_by_kind() {
        let e = read_text(Path::new("/dev/zero")).unwrap_err();
        assert_eq!(e.field, "(file)");
        assert!(e.value.contains("/dev/zero"), "{e}");
        assert!(e.reason.contains("character device"), "{e}");
        let e = read_text(Path::new("/")).unwrap_err();
        assert!(e.reason.contains("directory"), "{e}");
    }

    #[test]
    fn invalid_utf8_is_reported_with_line_and_column() {
        let dir = std::env::temp_dir().join(format!("visync-input-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.toml");
        std::fs::write(&p, b"name = \"x\"\nduration = \xff1.0\n").unwrap();
        let e = read_text(&p).unwrap_err();
        assert_eq!(e.field, "line 2, column 12", "{e}");
        assert_eq!(e.value, "byte 0xff", "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
