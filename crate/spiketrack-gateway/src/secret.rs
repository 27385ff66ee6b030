//! [`Secret`]: a token held in memory. Its `Debug` and `Display` never show it, so no log line, debug
//! dump of a configuration or of a parsed op can leak it, whatever the level.
use std::fmt;

/// A secret string (a token). Read it only with [`Secret::expose`], where it is compared or sent.
#[derive(Clone, PartialEq, Eq, Default)]
pub struct Secret(String);

impl Secret {
    /// Wraps `s`.
    pub fn new(s: impl Into<String>) -> Secret {
        Secret(s.into())
    }

    /// The secret itself, for comparing or sending it (never for logging).
    pub fn expose(&self) -> &str {
        &self.0
    }

    /// Whether it is empty.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl From<String> for Secret {
    fn from(s: String) -> Secret {
        Secret(s)
    }
}

impl From<&str> for Secret {
    fn from(s: &str) -> Secret {
        Secret(s.to_string())
    }
}

impl fmt::Debug for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Secret(<redacted>)")
    }
}

impl fmt::Display for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("<redacted>")
    }
}

/// `url` with its credentials replaced by `***`: the user information (`user:password@`) and every
/// query value (`?token=...`; a parameter without `=` is replaced whole), and the fragment. What is
/// left (scheme, host, port, path, parameter names) is enough to tell which robot it is.
pub fn redact_url(url: &str) -> String {
    let (scheme, rest) = match url.split_once("://") {
        Some((s, r)) => (Some(s), r),
        None => (None, url),
    };
    let rest = rest.split('#').next().unwrap_or("");
    let (before_query, query) = match rest.split_once('?') {
        Some((b, q)) => (b, Some(q)),
        None => (rest, None),
    };
    let (authority, path) = match before_query.find('/') {
        Some(i) => before_query.split_at(i),
        None => (before_query, ""),
    };
    let host = match authority.rsplit_once('@') {
        Some((_, h)) => format!("***@{h}"),
        None => authority.to_string(),
    };
    let mut out = String::new();
    if let Some(s) = scheme {
        out.push_str(s);
        out.push_str("://");
    }
    out.push_str(&host);
    out.push_str(path);
    if let Some(q) = query {
        out.push('?');
        let parts: Vec<String> = q
            .split('&')
            .map(|kv| match kv.split_once('=') {
                Some((k, _)) => format!("{k}=***"),
                None if kv.is_empty() => String::new(),
                None => "***".to_string(),
            })
            .collect();
        out.push_str(&parts.join("&"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_secret_never_prints() {
        let s = Secret::new("hunter2-0123456789abcdef");
        assert_eq!(format!("{s:?} {s}"), "Secret(<redacted>) <redacted>");
        #[derive(Debug)]
        #[allow(dead_code)]
        struct Holder {
            token: Option<Secret>,
        }
        let h = Holder {
            token: Some(s.clone()),
        };
        assert!(!format!("{h:?}").contains("hunter2"));
        assert_eq!(s.expose(), "hunter2-0123456789abcdef");
    }

    #[test]
    fn urls_lose_their_credentials() {
        for (url, want) in [
            ("ws://robot:9090", "ws://robot:9090"),
            (
                "ws://robot:9090/?token=SECRET",
                "ws://robot:9090/?token=***",
            ),
            (
                "wss://u:pw@robot/rb?a=1&token=SECRET&x",
                "wss://***@robot/rb?a=***&token=***&***",
            ),
            ("ws://robot?SECRET", "ws://robot?***"),
            ("ws://u@robot/#frag", "ws://***@robot/"),
            ("ws://a@b@robot:1/p", "ws://***@robot:1/p"),
        ] {
            assert_eq!(redact_url(url), want, "{url}");
        }
    }
}
