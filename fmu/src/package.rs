//! Writing `.fmu` archives: `modelDescription.xml`, the shared library as
//! `binaries/linux64/<modelIdentifier>.so`, and `resources/`.

use std::io::{Seek, Write};
use std::path::Path;

/// What goes into one `.fmu`.
pub struct FmuFiles<'a> {
    pub model_identifier: &'a str,
    pub model_description: &'a str,
    /// The built `libvisync_fmu.so`.
    pub library: &'a [u8],
    /// `(name, content)` below `resources/`.
    pub resources: Vec<(String, Vec<u8>)>,
}

/// Platform folder of this build (FMI 2.0 names).
pub fn platform() -> &'static str {
    match (std::env::consts::OS, std::env::consts::ARCH) {
        ("linux", "x86") => "linux32",
        ("linux", _) => "linux64",
        ("macos", _) => "darwin64",
        ("windows", "x86") => "win32",
        ("windows", _) => "win64",
        _ => "unknown",
    }
}

pub fn write_fmu(out: &Path, f: &FmuFiles) -> std::io::Result<()> {
    create_parent(out)?;
    write_fmu_to(std::fs::File::create(out)?, f)
}

/// The `.fmu` as bytes (an SSP archive holds its FMUs as files).
pub fn fmu_bytes(f: &FmuFiles) -> std::io::Result<Vec<u8>> {
    let mut buf = std::io::Cursor::new(Vec::new());
    write_fmu_to(&mut buf, f)?;
    Ok(buf.into_inner())
}

pub fn create_parent(out: &Path) -> std::io::Result<()> {
    match out.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => std::fs::create_dir_all(dir),
        _ => Ok(()),
    }
}

fn write_fmu_to(w: impl Write + Seek, f: &FmuFiles) -> std::io::Result<()> {
    let mut zip = zip::ZipWriter::new(w);
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .unix_permissions(0o644);
    let io = |e: zip::result::ZipError| std::io::Error::other(e.to_string());
    zip.start_file("modelDescription.xml", opts).map_err(io)?;
    zip.write_all(f.model_description.as_bytes())?;
    zip.add_directory("binaries/", opts).map_err(io)?;
    zip.add_directory(format!("binaries/{}/", platform()), opts)
        .map_err(io)?;
    zip.start_file(
        format!(
            "binaries/{}/{}{}",
            platform(),
            f.model_identifier,
            std::env::consts::DLL_SUFFIX
        ),
        opts.unix_permissions(0o755),
    )
    .map_err(io)?;
    zip.write_all(f.library)?;
    zip.add_directory("resources/", opts).map_err(io)?;
    for (name, content) in &f.resources {
        zip.start_file(format!("resources/{name}"), opts)
            .map_err(io)?;
        zip.write_all(content)?;
    }
    zip.finish().map_err(io)?;
    Ok(())
}
