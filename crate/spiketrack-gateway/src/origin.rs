//! Browser `Origin` checks on parsed origins: scheme, host and port compared as values, never as
//! strings with globs (so `http://localhost:*` does not match `http://localhost:80.evil.com`).
//!
//! An origin is `scheme://host[:port]` (RFC 6454 serialisation: no path, no user info); the host is
//! a DNS name or IPv4 address (letters, digits, `-`, `.`) or a bracketed IPv6 address. A missing
//! port is the scheme's default (80 for http and ws, 443 for https and wss). Anything else does not
//! parse and is refused.

/// A parsed origin.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Origin {
    /// Lower-case scheme.
    pub scheme: String,
    /// Lower-case host (IPv6 with its brackets).
    pub host: String,
    /// The port, explicit or the scheme's default (`None`: a scheme without one).
    pub port: Option<u16>,
}

/// An allow-list entry: an exact origin, or `scheme://host:*` for any port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OriginPattern {
    scheme: String,
    host: String,
    /// `None`: any port.
    port: Option<Option<u16>>,
}

/// Why an `--allow-origin` entry was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("origin pattern `{0}`: expected scheme://host, scheme://host:port or scheme://host:* (a port wildcard is the only wildcard)")]
pub struct PatternError(pub String);

fn default_port(scheme: &str) -> Option<u16> {
    match scheme {
        "http" | "ws" => Some(80),
        "https" | "wss" => Some(443),
        _ => None,
    }
}

/// Splits `scheme://host[:port]`; the port part is returned raw (without the colon).
fn split(s: &str) -> Option<(String, String, Option<&str>)> {
    if !s.is_ascii() {
        return None;
    }
    let (scheme, rest) = s.split_once("://")?;
    let mut sc = scheme.chars();
    if !sc.next()?.is_ascii_alphabetic()
        || !sc.all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'))
    {
        return None;
    }
    let (host, port) = if let Some(v6) = rest.strip_prefix('[') {
        let (addr, after) = v6.split_once(']')?;
        if addr.is_empty()
            || !addr
                .chars()
                .all(|c| c.is_ascii_hexdigit() || c == ':' || c == '.')
        {
            return None;
        }
        let port = match after {
            "" => None,
            p => Some(p.strip_prefix(':')?),
        };
        (format!("[{addr}]"), port)
    } else {
        let (host, port) = match rest.split_once(':') {
            Some((h, p)) => (h, Some(p)),
            None => (rest, None),
        };
        let label_ok = |l: &str| {
            !l.is_empty()
                && l.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
                && !l.starts_with('-')
                && !l.ends_with('-')
        };
        if !host.split('.').all(label_ok) {
            return None;
        }
        (host.to_string(), port)
    };
    Some((scheme.to_ascii_lowercase(), host.to_ascii_lowercase(), port))
}

fn parse_port(p: &str) -> Option<u16> {
    if p.is_empty() || p.len() > 5 || !p.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    p.parse::<u16>().ok().filter(|p| *p != 0)
}

impl Origin {
    /// Parses an `Origin` header value; `None` for anything that is not a plain origin
    /// (including `null`, paths, user info, a non-numeric port).
    pub fn parse(s: &str) -> Option<Origin> {
        let (scheme, host, port) = split(s)?;
        let port = match port {
            None => default_port(&scheme),
            Some(p) => Some(parse_port(p)?),
        };
        Some(Origin { scheme, host, port })
    }
}

impl OriginPattern {
    /// Parses an allow-list entry.
    pub fn parse(s: &str) -> Result<OriginPattern, PatternError> {
        let err = || PatternError(s.to_string());
        let (scheme, host, port) = split(s).ok_or_else(err)?;
        let port = match port {
            Some("*") => None,
            None => Some(default_port(&scheme)),
            Some(p) => Some(Some(parse_port(p).ok_or_else(err)?)),
        };
        Ok(OriginPattern { scheme, host, port })
    }

    /// Whether `o` is allowed by this entry.
    pub fn matches(&self, o: &Origin) -> bool {
        self.scheme == o.scheme && self.host == o.host && self.port.is_none_or(|p| p == o.port)
    }
}

/// The default allow-list: pages served from this machine (http and https on `localhost`,
/// `127.0.0.1` and `[::1]`, any port).
pub fn default_patterns() -> Vec<String> {
    let mut v = Vec::new();
    for host in ["localhost", "127.0.0.1", "[::1]"] {
        for scheme in ["http", "https"] {
            v.push(format!("{scheme}://{host}:*"));
        }
    }
    v
}

/// Whether the `Origin` header values of a request are allowed: no header passes (not a browser);
/// one header must parse (UTF-8, a plain origin) and match a pattern; several headers are refused.
pub fn origin_allowed<'a>(
    patterns: &[OriginPattern],
    mut values: impl Iterator<Item = &'a [u8]>,
) -> Result<(), String> {
    let Some(first) = values.next() else {
        return Ok(());
    };
    if values.next().is_some() {
        return Err("several Origin headers".into());
    }
    let s =
        std::str::from_utf8(first).map_err(|_| "an Origin header that is not UTF-8".to_string())?;
    let o =
        Origin::parse(s).ok_or_else(|| format!("an Origin header that is not an origin: {s:?}"))?;
    if patterns.iter().any(|p| p.matches(&o)) {
        Ok(())
    } else {
        Err(format!("origin {s:?} is not allowed"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allowed(pats: &[&str], origin: &str) -> bool {
        let p: Vec<_> = pats
            .iter()
            .map(|s| OriginPattern::parse(s).unwrap())
            .collect();
        origin_allowed(&p, std::iter::once(origin.as_bytes())).is_ok()
    }

    #[test]
    fn ports_hosts_and_schemes_compare_as_values() {
        let d: Vec<String> = default_patterns();
        let d: Vec<&str> = d.iter().map(String::as_str).collect();
        for ok in [
            "http://localhost",
            "http://localhost:8080",
            "https://localhost:5173",
            "http://127.0.0.1:9090",
            "http://[::1]:8080",
            "http://LOCALHOST:8080",
        ] {
            assert!(allowed(&d, ok), "{ok}");
        }
        for bad in [
            "http://localhost:80.evil.com",
            "http://localhost.evil.com",
            "http://localhost:8080/",
            "http://localhost:8080/x",
            "http://user@localhost",
            "http://localhost:",
            "http://localhost:0",
            "http://localhost:99999",
            "http://127.0.0.1.evil.com",
            "http://[::2]:80",
            "null",
            "file://",
            "ftp://localhost:21",
            "http://evil.example",
            "",
        ] {
            assert!(!allowed(&d, bad), "{bad}");
        }
        // exact entries carry their default port
        let e = ["https://ui.example"];
        assert!(allowed(&e, "https://ui.example"));
        assert!(allowed(&e, "https://ui.example:443"));
        assert!(!allowed(&e, "https://ui.example:8443"));
        assert!(!allowed(&e, "http://ui.example"));
        assert!(!allowed(&e, "https://ui.example.evil"));
        assert!(!allowed(&e, "https://evil-ui.example"));
        assert!(allowed(
            &["http://ui.example:8080"],
            "http://ui.example:8080"
        ));
        // patterns with other wildcards are refused, not guessed at
        for bad in [
            "http://*.example",
            "http://localhost:8*",
            "localhost",
            "http://a/b",
        ] {
            assert!(OriginPattern::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn several_or_non_utf8_origins_are_refused() {
        let p = vec![OriginPattern::parse("http://localhost:*").unwrap()];
        assert!(origin_allowed(&p, std::iter::empty()).is_ok());
        let two: [&[u8]; 2] = [b"http://localhost:1", b"http://evil.example"];
        assert!(origin_allowed(&p, two.into_iter()).is_err());
        let bad: [&[u8]; 1] = [b"http://localhost:1\xff"];
        assert!(origin_allowed(&p, bad.into_iter()).is_err());
    }
}
