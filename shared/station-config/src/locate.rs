//! Turning byte offsets into line/column and into the dotted field path a user would recognise.
//!
//! toml's own errors carry only a span and a message, so the path is reconstructed from the text:
//! the last table header before the offset (counting `[[service]]` headers to get the index) plus
//! the keys written before the offset on its own line.

/// 1-based (line, column) of a byte offset; column counts characters.
pub(crate) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line = before.matches('\n').count() + 1;
    (line, before[line_start..].chars().count() + 1)
}

/// Dotted path of the value at `offset`, e.g. `service[1].camera.width`; "" if nothing is known.
pub(crate) fn field_at(text: &str, offset: usize) -> String {
    let mut table = String::new();
    let mut service: Option<usize> = None;
    let mut start = 0;
    for line in text.split_inclusive('\n') {
        let end = start + line.len();
        if start > offset {
            break;
        }
        if line.trim_start().starts_with('[') {
            // A header on the error's own line counts too: missing-field errors point at it.
            table = header_path(line.trim_start(), &mut service);
        } else if offset < end {
            let key = line
                .get(..offset - start)
                .map(key_before)
                .unwrap_or_default();
            return join(&table, &key);
        }
        start = end;
    }
    table
}

/// `[station]` -> "station", `[[service]]` -> "service[N]", `[service.camera]` -> "service[N].camera".
fn header_path(header: &str, service: &mut Option<usize>) -> String {
    let is_array = header.starts_with("[[");
    let inner = header.trim_start_matches('[');
    let inner = inner.split(']').next().unwrap_or("");
    let name: String = inner
        .split('.')
        .map(|p| p.trim().trim_matches(|c| c == '"' || c == '\''))
        .collect::<Vec<_>>()
        .join(".");
    if is_array && name == "service" {
        let index = service.map_or(0, |i| i + 1);
        *service = Some(index);
        return format!("service[{index}]");
    }
    match (name.strip_prefix("service."), *service) {
        (Some(rest), Some(index)) => format!("service[{index}].{rest}"),
        _ => name,
    }
}

/// Keys that lead to the end of `prefix` (part of one line), following inline tables:
/// `restart = { policy = ` -> "restart.policy".
fn key_before(prefix: &str) -> String {
    let mut open: Vec<String> = Vec::new(); // keys of the inline tables we are inside
    let mut parts: Vec<String> = Vec::new(); // dotted key being read
    let mut word = String::new();
    let mut assigned: Option<String> = None; // key whose value we are in
    let mut in_value = false;
    let mut array_depth = 0usize;
    let mut chars = prefix.chars();
    while let Some(c) = chars.next() {
        if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
            if !in_value {
                word.push(c);
            }
            continue;
        }
        if !word.is_empty() {
            parts.push(std::mem::take(&mut word));
        }
        match c {
            '"' | '\'' => {
                let mut s = String::new();
                let mut escaped = false;
                for q in chars.by_ref() {
                    if escaped {
                        escaped = false;
                    } else if q == '\\' && c == '"' {
                        escaped = true;
                        continue;
                    } else if q == c {
                        break;
                    }
                    s.push(q);
                }
                if !in_value {
                    parts.push(s);
                }
            }
            '#' => break,
            '=' if !in_value => {
                assigned = Some(std::mem::take(&mut parts).join("."));
                in_value = true;
            }
            '[' if in_value => array_depth += 1,
            ']' if in_value => array_depth = array_depth.saturating_sub(1),
            '{' => {
                open.extend(assigned.take());
                in_value = false;
                array_depth = 0;
            }
            '}' => {
                open.pop();
                assigned = None;
                parts.clear();
            }
            ',' if array_depth == 0 => {
                assigned = None;
                parts.clear();
                in_value = false;
            }
            _ => {}
        }
    }
    open.extend(assigned);
    open.join(".")
}

fn join(table: &str, key: &str) -> String {
    match (table.is_empty(), key.is_empty()) {
        (_, true) => table.to_string(),
        (true, false) => key.to_string(),
        (false, false) => format!("{table}.{key}"),
    }
}

/// The name in "unknown field `x`, expected ..." / "missing field `x`".
pub(crate) fn named_field(message: &str) -> Option<&str> {
    let rest = message
        .strip_prefix("unknown field `")
        .or_else(|| message.strip_prefix("missing field `"))?;
    rest.split('`').next()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "[station]\nname = \"a\"\n\n[[service]]\nname = \"x\"\n\n[[service]]\n\
        restart = { policy = \"sometimes\", max_restarts = 3 }\n[service.camera]\nwidth = -1\n";

    fn at(needle: &str) -> String {
        field_at(TEXT, TEXT.find(needle).expect("needle in text"))
    }

    #[test]
    fn paths() {
        assert_eq!(at("\"a\""), "station.name");
        assert_eq!(at("\"x\""), "service[0].name");
        assert_eq!(at("\"sometimes\""), "service[1].restart.policy");
        assert_eq!(at("3 }"), "service[1].restart.max_restarts");
        assert_eq!(at("-1"), "service[1].camera.width");
        assert_eq!(at("[service.camera]"), "service[1].camera");
        assert_eq!(field_at("x = [1, \"a\"]", 8), "x");
        assert_eq!(field_at("a.b = 1", 6), "a.b");
    }

    #[test]
    fn positions() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
        assert_eq!(line_col("ab\n", 99), (2, 1));
    }

    #[test]
    fn names() {
        assert_eq!(
            named_field("unknown field `foo`, expected `name`"),
            Some("foo")
        );
        assert_eq!(named_field("missing field `binary`"), Some("binary"));
        assert_eq!(named_field("invalid type"), None);
    }
}
