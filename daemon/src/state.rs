//! What the daemon keeps across restarts in its state directory (`$STATE_DIRECTORY`, set by
//! systemd's `StateDirectory=clampd`: `/var/lib/clampd`): the F/T biases of the last tare
//! (`ft_bias.json`). A start-up that adopts a clamped object cannot tare (the tare would subtract
//! the squeeze) and uses these instead. Without `$STATE_DIRECTORY` nothing is kept.

use std::io::Read;
use std::path::{Path, PathBuf};

use nalgebra::Vector6;

/// The bias file's name in the state directory.
pub const FT_BIAS_FILE: &str = "ft_bias.json";

/// Largest bias file read (bytes): two rows of six numbers fit many times over.
const MAX_BYTES: u64 = 4096;

#[derive(Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct BiasFile {
    /// Left sensor, sensor frame `[m; f]`, SI.
    left: [f64; 6],
    /// Right sensor.
    right: [f64; 6],
}

/// The state directory from the environment (the first of systemd's colon-separated list).
pub fn state_dir() -> Option<PathBuf> {
    let v = std::env::var_os("STATE_DIRECTORY")?;
    let first = v.to_string_lossy().split(':').next()?.to_string();
    (!first.is_empty()).then(|| PathBuf::from(first))
}

/// The biases kept in `dir`, `Ok(None)` if there is no file. An unreadable, oversized or
/// malformed file (or a non-finite value) is an error naming the file.
pub fn load_ft_biases(dir: &Path) -> Result<Option<[Vector6<f64>; 2]>, String> {
    let path = dir.join(FT_BIAS_FILE);
    let file = match std::fs::File::open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    let mut text = String::new();
    file.take(MAX_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    if text.len() as u64 > MAX_BYTES {
        return Err(format!("{}: larger than {MAX_BYTES} bytes", path.display()));
    }
    let b: BiasFile =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    if !b.left.iter().chain(&b.right).all(|v| v.is_finite()) {
        return Err(format!("{}: a bias is not finite", path.display()));
    }
    Ok(Some([
        Vector6::from_column_slice(&b.left),
        Vector6::from_column_slice(&b.right),
    ]))
}

/// Writes the biases to `dir` atomically and durably: a temporary file, flushed to the disk
/// (`fsync`), renamed over the old one, then the directory flushed, so a power cut of the PC right
/// after a tare leaves either the old file or the new one, never an empty one (the case the file
/// exists for: the drives keep holding while the PC reboots).
pub fn save_ft_biases(dir: &Path, b: &[Vector6<f64>; 2]) -> Result<(), String> {
    let row = |v: &Vector6<f64>| [v[0], v[1], v[2], v[3], v[4], v[5]];
    let text = serde_json::to_string(&BiasFile {
        left: row(&b[0]),
        right: row(&b[1]),
    })
    .map_err(|e| e.to_string())?;
    let path = dir.join(FT_BIAS_FILE);
    let tmp = dir.join(format!("{FT_BIAS_FILE}.tmp"));
    let io = |p: &Path, e: std::io::Error| format!("{}: {e}", p.display());
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp).map_err(|e| io(&tmp, e))?;
        f.write_all(text.as_bytes()).map_err(|e| io(&tmp, e))?;
        f.sync_all().map_err(|e| io(&tmp, e))?;
    }
    std::fs::rename(&tmp, &path).map_err(|e| io(&path, e))?;
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| io(dir, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn biases_round_trip_and_bad_files_are_errors_naming_the_file() {
        let dir = std::env::temp_dir().join(format!("clampd-state-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(load_ft_biases(&dir).unwrap(), None);
        let b = [
            Vector6::new(0.01, -0.02, 0.03, 0.4, -0.3, 0.25),
            Vector6::new(-0.01, 0.0, 0.5, 1.0, 2.0, -3.0),
        ];
        save_ft_biases(&dir, &b).unwrap();
        assert_eq!(load_ft_biases(&dir).unwrap(), Some(b));
        for bad in [
            "{}",
            "{\"left\":[1,2,3,4,5,6],\"right\":[1,2,3,4,5]}",
            "{\"left\":[1,2,3,4,5,6],\"right\":[1,2,3,4,5,6],\"x\":1}",
            "{\"left\":[1,2,3,4,5,6],\"right\":[1,2,3,4,5,1e999]}",
        ] {
            std::fs::write(dir.join(FT_BIAS_FILE), bad).unwrap();
            let e = load_ft_biases(&dir).unwrap_err();
            assert!(e.contains(FT_BIAS_FILE), "{bad}: {e}");
        }
        std::fs::write(dir.join(FT_BIAS_FILE), " ".repeat(5000)).unwrap();
        assert!(load_ft_biases(&dir).unwrap_err().contains("larger than"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
