//! Station overlays: a second TOML file laid over a station file at load time, so a test or an
//! operator runs a station file with some settings changed (the fake robot's address, synthetic
//! cameras in place of the V4L2 devices) without editing it.
//!
//! An overlay has the station file's shape:
//!
//! ```toml
//! [station]
//! ready_timeout_ms = 30000          # replaces the station file's value
//!
//! [[service]]
//! name = "arm"                      # which service (it must exist in the station file)
//! [service.arm]                     # replaces that service's whole `arm` table
//! backend = "franka"
//! robot_ip = "127.0.0.1"
//! ```
//!
//! Each key given replaces the station file's key of the same name, whole: `[station]` keys one
//! by one, and in a `[[service]]` entry (found by `name`) each top-level key, so a role table is
//! replaced as a unit (a synthetic camera must not keep the V4L2 camera's `device`). Nothing is
//! merged deeper, so what a service runs with is always the overlay's table as written. The
//! merged station is then validated as a whole.

use std::path::Path;
use toml::{Table, Value};

/// Why an overlay cannot be laid over a station file: each names the overlay's file and key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OverlayError {
    #[error("{file}: {message}")]
    Read { file: String, message: String },
    #[error("{file}: {field}: {message}")]
    Field {
        file: String,
        field: String,
        message: String,
    },
}

/// Lays `overlay` (the text of `overlay_path`) over the station file's `base` table.
pub(crate) fn apply(
    base: &mut Table,
    overlay: &str,
    overlay_path: &Path,
) -> Result<(), OverlayError> {
    let file = overlay_path.display().to_string();
    let field = |field: String, message: &str| OverlayError::Field {
        file: file.clone(),
        field,
        message: message.to_string(),
    };
    let overlay: Table = overlay
        .parse()
        .map_err(|e: toml::de::Error| OverlayError::Read {
            file: file.clone(),
            message: e.to_string(),
        })?;
    for (key, value) in overlay {
        match (key.as_str(), value) {
            ("station", Value::Table(keys)) => {
                let Some(Value::Table(station)) = base.get_mut("station") else {
                    return Err(field(
                        "station".into(),
                        "the station file has no [station] table",
                    ));
                };
                station.extend(keys);
            }
            ("service", Value::Array(entries)) => {
                for (i, entry) in entries.into_iter().enumerate() {
                    replace_service_keys(base, entry, i, &field)?;
                }
            }
            ("station", _) => return Err(field(key, "must be a table ([station])")),
            ("service", _) => return Err(field(key, "must be an array of tables ([[service]])")),
            _ => {
                return Err(field(
                    key,
                    "unknown key: an overlay holds [station] keys and [[service]] entries",
                ));
            }
        }
    }
    Ok(())
}

fn replace_service_keys(
    base: &mut Table,
    entry: Value,
    i: usize,
    field: &dyn Fn(String, &str) -> OverlayError,
) -> Result<(), OverlayError> {
    let at = format!("service[{i}]");
    let Value::Table(mut keys) = entry else {
        return Err(field(at, "must be a table"));
    };
    let Some(Value::String(name)) = keys.remove("name") else {
        return Err(field(
            format!("{at}.name"),
            "missing: an overlay's [[service]] entry names the service it changes",
        ));
    };
    let services = match base.get_mut("service") {
        Some(Value::Array(services)) => services,
        _ => {
            return Err(field(
                format!("{at}.name"),
                "the station file has no services",
            ));
        }
    };
    let target = services.iter_mut().find_map(|s| match s {
        Value::Table(t) if t.get("name").and_then(Value::as_str) == Some(name.as_str()) => Some(t),
        _ => None,
    });
    let Some(target) = target else {
        return Err(field(
            format!("{at}.name"),
            &format!("no service named {name:?} in the station file"),
        ));
    };
    target.extend(keys);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
[station]
name = "s"
ready_timeout_ms = 1000

[[service]]
name = "cam"
binary = "camera"
[service.camera]
name = "top"
source = "v4l2"
device = "/dev/video0"

[[service]]
name = "arm"
binary = "arm"
"#;

    fn base() -> Table {
        BASE.parse().unwrap()
    }

    #[test]
    fn keys_given_replace_whole_and_others_stay() {
        let mut t = base();
        let overlay = r#"
[station]
ready_timeout_ms = 5000
[[service]]
name = "cam"
[service.camera]
name = "top"
source = "synthetic"
"#;
        apply(&mut t, overlay, Path::new("o.toml")).unwrap();
        assert_eq!(t["station"]["ready_timeout_ms"].as_integer(), Some(5000));
        assert_eq!(t["station"]["name"].as_str(), Some("s"));
        let cam = &t["service"][0]["camera"];
        assert_eq!(cam["source"].as_str(), Some("synthetic"));
        // The whole table was replaced: the V4L2 device is gone.
        assert!(cam.get("device").is_none());
        assert_eq!(t["service"][0]["binary"].as_str(), Some("camera"));
        assert_eq!(t["service"][1]["name"].as_str(), Some("arm"));
    }

    #[test]
    fn an_unknown_service_or_key_is_named_with_the_overlay_file() {
        let cases = [
            (
                "[[service]]\nname = \"hand\"\n",
                "service[0].name",
                "no service named \"hand\"",
            ),
            (
                "[[service]]\nbinary = \"x\"\n",
                "service[0].name",
                "missing",
            ),
            ("[camera]\nx = 1\n", "camera", "unknown key"),
            ("station = 3\n", "station", "must be a table"),
        ];
        for (overlay, want_field, want) in cases {
            let e = apply(&mut base(), overlay, Path::new("fakes.toml")).unwrap_err();
            let OverlayError::Field {
                file,
                field,
                message,
            } = &e
            else {
                panic!("{overlay}: {e}")
            };
            assert_eq!(file, "fakes.toml");
            assert_eq!(field, want_field, "{overlay}");
            assert!(message.contains(want), "{overlay}: {message}");
        }
        let e = apply(&mut base(), "[station\n", Path::new("fakes.toml")).unwrap_err();
        assert!(matches!(e, OverlayError::Read { .. }), "{e}");
    }
}
