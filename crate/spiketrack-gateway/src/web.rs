//! The web shell's static files (`--web DIR`), served without leaving the folder: every request path
//! is resolved by the file system (symlinks included) and refused unless its canonical form lies
//! under the folder's; any path component starting with `.` (dotfiles, `.git/`) is a 404; every
//! response carries the security headers ([`security_headers`]).
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::response::{IntoResponse, Response};
use std::path::{Path, PathBuf};

/// The page's Content-Security-Policy. What `web/` loads: its own scripts (the page is an ES
/// module, the tracker a module worker), the wasm package (fetched, then compiled: that needs
/// `'wasm-unsafe-eval'`), its stylesheet, a `data:` favicon, the camera (a `MediaStream`), and
/// websockets to the gateway or to any rosbridge URL typed in the robot panel (`ws:` and `wss:`).
/// Nothing inline, no eval, no frames, no plugins, no forms.
pub const CSP: &str = "default-src 'none'; script-src 'self' 'wasm-unsafe-eval'; \
worker-src 'self'; connect-src 'self' ws: wss:; img-src 'self' data: blob:; style-src 'self'; \
media-src 'self' blob: mediastream:; font-src 'self'; base-uri 'none'; form-action 'none'; \
frame-ancestors 'none'; object-src 'none'";

/// Adds `X-Content-Type-Options: nosniff`, the CSP, `Referrer-Policy: no-referrer`,
/// `X-Frame-Options: DENY` and `Cache-Control: no-cache` to every HTTP response.
pub fn security_headers(h: &mut HeaderMap) {
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
}

/// Why `--web` was refused.
#[derive(Debug, thiserror::Error)]
pub enum WebRootError {
    /// It does not exist or cannot be read.
    #[error("--web {0}: {1}")]
    Missing(PathBuf, std::io::Error),
    /// It is not a directory.
    #[error("--web {0}: not a directory")]
    NotADirectory(PathBuf),
    /// The file system's root or a system folder (it would serve the machine's files).
    #[error("--web {0}: refusing to serve the system folder {1}")]
    SystemFolder(PathBuf, PathBuf),
    /// A folder without an `index.html` is not a web shell (and could be any folder).
    #[error("--web {0}: no index.html in it (a web folder is served, not any folder)")]
    NoIndex(PathBuf),
}

/// Folders never served, nor anything under them: the machine's configuration, state and secrets.
const SYSTEM_TREES: &[&str] = &["/etc", "/proc", "/sys", "/dev", "/boot", "/run"];
/// Folders never served themselves (their subfolders may be web folders, e.g. `/var/www`).
const SYSTEM_FOLDERS: &[&str] = &[
    "/", "/bin", "/sbin", "/lib", "/lib64", "/usr", "/var", "/home", "/root", "/opt", "/srv",
    "/tmp", "/mnt", "/media",
];

/// The served folder, canonicalised once at start.
#[derive(Debug, Clone)]
pub struct WebRoot {
    root: PathBuf,
}

/// One path component of a request, percent-decoded; `None` for anything that could escape or
/// hide: `.`-prefixed names (also `..`), separators or NUL after decoding, invalid escapes or UTF-8.
fn component(raw: &str) -> Option<String> {
    let b = raw.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = b.get(i + 1..i + 3)?;
            let s = std::str::from_utf8(hex).ok()?;
            out.push(u8::from_str_radix(s, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    let s = String::from_utf8(out).ok()?;
    if s.starts_with('.') || s.contains(['/', '\\', '\0']) {
        return None;
    }
    Some(s)
}

impl WebRoot {
    /// Checks that `dir` is a readable directory holding an `index.html` (a regular file inside
    /// it), neither the file system's root nor a system folder, and canonicalises it.
    pub fn new(dir: &Path) -> Result<WebRoot, WebRootError> {
        let root = std::fs::canonicalize(dir).map_err(|e| WebRootError::Missing(dir.into(), e))?;
        let meta = std::fs::metadata(&root).map_err(|e| WebRootError::Missing(dir.into(), e))?;
        if !meta.is_dir() {
            return Err(WebRootError::NotADirectory(dir.into()));
        }
        let system = SYSTEM_FOLDERS.iter().any(|f| root == Path::new(f))
            || SYSTEM_TREES.iter().any(|t| root.starts_with(t));
        if system {
            return Err(WebRootError::SystemFolder(dir.into(), root));
        }
        let index = std::fs::canonicalize(root.join("index.html"))
            .ok()
            .filter(|i| i.starts_with(&root) && i.is_file());
        if index.is_none() {
            return Err(WebRootError::NoIndex(dir.into()));
        }
        Ok(WebRoot { root })
    }

    /// The file a request path names, if it is a regular file whose canonical path is under the
    /// root (a directory names its `index.html`).
    pub async fn resolve(&self, uri_path: &str) -> Option<PathBuf> {
        let mut p = self.root.clone();
        for raw in uri_path.split('/').filter(|c| !c.is_empty()) {
            p.push(component(raw)?);
        }
        let mut real = tokio::fs::canonicalize(&p).await.ok()?;
        if !real.starts_with(&self.root) {
            return None;
        }
        let mut meta = tokio::fs::metadata(&real).await.ok()?;
        if meta.is_dir() {
            real = tokio::fs::canonicalize(real.join("index.html"))
                .await
                .ok()?;
            if !real.starts_with(&self.root) {
                return None;
            }
            meta = tokio::fs::metadata(&real).await.ok()?;
        }
        meta.is_file().then_some(real)
    }
}

/// A plain response with the security headers.
pub fn plain(status: StatusCode, body: &'static str) -> Response {
    let mut r = (status, body).into_response();
    security_headers(r.headers_mut());
    r
}

/// Serves `req` from `root` (GET and HEAD only).
pub async fn serve_file(root: &WebRoot, req: axum::extract::Request) -> Response {
    use tower::ServiceExt;
    if req.method() != Method::GET && req.method() != Method::HEAD {
        return plain(StatusCode::METHOD_NOT_ALLOWED, "method not allowed\n");
    }
    let Some(path) = root.resolve(req.uri().path()).await else {
        return plain(StatusCode::NOT_FOUND, "not found\n");
    };
    let mut r = match tower_http::services::ServeFile::new(path)
        .oneshot(req)
        .await
    {
        Ok(r) => r.into_response(),
        Err(never) => match never {},
    };
    security_headers(r.headers_mut());
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn system_folders_and_folders_without_an_index_are_refused() {
        for d in ["/", "/etc", "/usr", "/proc/self", "/tmp"] {
            assert!(
                matches!(
                    WebRoot::new(Path::new(d)),
                    Err(WebRootError::SystemFolder(..))
                ),
                "{d}"
            );
        }
        let dir = std::env::temp_dir().join(format!("spiketrack-webroot-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("index.html")).unwrap(); // a folder, not a file
        assert!(matches!(WebRoot::new(&dir), Err(WebRootError::NoIndex(_))));
        std::fs::remove_dir(dir.join("index.html")).unwrap();
        std::fs::write(dir.join("index.html"), "<title>x</title>").unwrap();
        assert!(WebRoot::new(&dir).is_ok());
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn components_that_could_escape_are_refused() {
        assert_eq!(component("app.js").as_deref(), Some("app.js"));
        assert_eq!(component("a%20b.js").as_deref(), Some("a b.js"));
        for bad in [
            "..", ".", ".git", ".env", "%2e%2e", "%2E", "a%2fb", "a%5cb", "a%00", "%zz", "%f",
            "%ff",
        ] {
            assert!(component(bad).is_none(), "{bad}");
        }
    }
}
