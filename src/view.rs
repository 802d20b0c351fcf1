//! `duethoi view`: serves the browser viewer (`viewer/index.html`, three.js from
//! `viewer/node_modules`) and one motion on 127.0.0.1, so a browser can open it at the printed
//! URL. A small HTTP/1.1 server for GET requests only: the viewer's page, the three.js module
//! files, and the motion as `/motion.glb` (and `/motion.json` when it came from a motion JSON).
//! Nothing outside those is served, and it listens on the loopback address alone.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use crate::error::{Error, Result};

/// The folders of the three.js package the page imports from (its import map).
const THREE_FOLDERS: [&str; 2] = ["node_modules/three/build/", "node_modules/three/examples/jsm/"];

/// The checkout's `viewer/` folder, or `$DUETHOI_VIEWER`.
pub fn default_dir() -> PathBuf {
    std::env::var_os("DUETHOI_VIEWER")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/viewer")))
}

/// What the server hands out: the viewer folder and the motion's bytes.
#[derive(Clone, Debug)]
pub struct ViewerFiles {
    /// The viewer folder: `index.html` and `node_modules/three`.
    pub dir: PathBuf,
    /// The scene, served as `/motion.glb`.
    pub glb: Vec<u8>,
    /// The motion JSON, served as `/motion.json`, when there is one.
    pub json: Option<Vec<u8>>,
}

/// A bound viewer server; [`ViewerServer::serve`] answers requests until the process is
/// interrupted.
pub struct ViewerServer {
    listener: TcpListener,
    files: Arc<ViewerFiles>,
}

impl ViewerServer {
    /// Checks that the viewer folder holds the page and three.js, and listens on
    /// `127.0.0.1:port` (`0`: a free port the system picks).
    pub fn bind(port: u16, files: ViewerFiles) -> Result<Self> {
        let page = files.dir.join("index.html");
        let three = files.dir.join(THREE_FOLDERS[0]).join("three.module.js");
        for (path, fix) in [
            (&page, "the checkout's viewer/ folder, or pass --viewer DIR".to_string()),
            (&three, format!("install three.js: npm ci --prefix {} --omit=dev", files.dir.display())),
        ] {
            if !path.is_file() {
                return Err(Error::InvalidArgument {
                    what: "--viewer",
                    message: format!("{} is missing ({fix})", path.display()),
                });
            }
        }
        let listener = TcpListener::bind(("127.0.0.1", port))
            .map_err(|source| Error::Io { path: PathBuf::from(format!("127.0.0.1:{port}")), source })?;
        Ok(Self { listener, files: Arc::new(files) })
    }

    /// The page's address with the motion's files in its query.
    pub fn url(&self) -> String {
        let port = self.listener.local_addr().map(|a| a.port()).unwrap_or(0);
        let json = if self.files.json.is_some() { "&json=motion.json" } else { "" };
        format!("http://127.0.0.1:{port}/?glb=motion.glb{json}")
    }

    /// Answers requests, each on its own thread, until a signal arrives
    /// ([`crate::interrupt::requested`]).
    pub fn serve(self) -> Result<()> {
        let io = |source| Error::Io { path: PathBuf::from(self.url()), source };
        // Polled, so that an interrupt is seen between connections.
        self.listener.set_nonblocking(true).map_err(io)?;
        while !crate::interrupt::requested() {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    let files = Arc::clone(&self.files);
                    std::thread::spawn(move || answer(stream, &files));
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(50))
                }
                Err(e) => return Err(io(e)),
            }
        }
        Ok(())
    }
}

/// The body and content type for a request path, or `None` (404).
fn lookup(files: &ViewerFiles, path: &str) -> Option<(Vec<u8>, &'static str)> {
    let path = path.split(['?', '#']).next().unwrap_or("");
    match path {
        "/" | "/index.html" => {
            std::fs::read(files.dir.join("index.html")).ok().map(|b| (b, "text/html; charset=utf-8"))
        }
        "/motion.glb" => Some((files.glb.clone(), "model/gltf-binary")),
        "/motion.json" => files.json.clone().map(|b| (b, "application/json")),
        _ => {
            let relative = path.strip_prefix('/')?;
            let inside = THREE_FOLDERS.iter().any(|f| relative.starts_with(f))
                && Path::new(relative).components().all(|c| matches!(c, Component::Normal(_)));
            let kind = match Path::new(relative).extension()?.to_str()? {
                "js" => "text/javascript; charset=utf-8",
                _ => return None,
            };
            inside.then(|| std::fs::read(files.dir.join(relative)).ok()).flatten().map(|b| (b, kind))
        }
    }
}

/// Reads one request and writes its answer; a client that goes away mid-way is no error.
fn answer(stream: TcpStream, files: &ViewerFiles) {
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_read_timeout(Some(Duration::from_secs(10)));
    let mut reader = BufReader::new(&stream);
    let mut request_line = String::new();
    if reader.read_line(&mut request_line).is_err() {
        return;
    }
    // Headers are read and ignored.
    let mut line = String::new();
    while reader.read_line(&mut line).is_ok_and(|n| n > 0) && line.trim_end() != "" {
        line.clear();
    }
    let mut parts = request_line.split_whitespace();
    let (method, path) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let (status, body, kind) = match (method, lookup(files, path)) {
        ("GET", Some((body, kind))) => ("200 OK", body, kind),
        ("GET", None) => ("404 Not Found", format!("{path} is not served here\n").into_bytes(), "text/plain"),
        _ => ("405 Method Not Allowed", b"only GET\n".to_vec(), "text/plain"),
    };
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\n\
         Connection: close\r\n\r\n",
        body.len()
    );
    let mut stream = &stream;
    let _ = stream.write_all(head.as_bytes()).and_then(|()| stream.write_all(&body));
}
