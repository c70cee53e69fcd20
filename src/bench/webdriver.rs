//! A minimal WebDriver client: `chromedriver` started on a free local port in a
//! process group of its own, one headless Chromium session, HTTP/1.1 over a plain TCP
//! socket (std only). Dropping the [`Driver`] ends the browser session and kills the
//! whole group (chromedriver and every Chromium process it started), so nothing is
//! left behind when its owner fails or panics.
//!
//! Used by `affectrl bench study` (the study's pages in a real browser) and by the
//! study's browser tests.

use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use thiserror::Error;

/// Debian's Chromium.
pub const CHROMIUM: &str = "/usr/bin/chromium";

#[derive(Debug, Error)]
#[error("WebDriver: {0}")]
pub struct WebDriverError(pub String);

type Result<T> = std::result::Result<T, WebDriverError>;

fn fail(what: impl std::fmt::Display) -> WebDriverError {
    WebDriverError(what.to_string())
}

/// One request to chromedriver on `port`; its JSON answer.
pub fn http(port: u16, method: &str, path: &str, body: Option<&Value>) -> Result<Value> {
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let mut s = TcpStream::connect(("127.0.0.1", port))
        .map_err(|e| fail(format!("connecting to chromedriver on port {port}: {e}")))?;
    s.set_read_timeout(Some(Duration::from_secs(60)))
        .map_err(fail)?;
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .map_err(|e| fail(format!("{method} {path}: {e}")))?;
    // chromedriver says `Connection: close` but keeps the socket open: read the head,
    // then exactly Content-Length bytes (reading to the end waits for the timeout).
    let mut reader = BufReader::new(s);
    let mut length = 0usize;
    loop {
        let mut line = String::new();
        reader
            .read_line(&mut line)
            .map_err(|e| fail(format!("chromedriver's answer to {method} {path}: {e}")))?;
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some((name, value)) = line.split_once(':') {
            if name.eq_ignore_ascii_case("content-length") {
                length = value
                    .trim()
                    .parse()
                    .map_err(|_| fail(format!("a Content-Length of {value:?}")))?;
            }
        }
    }
    let mut payload = vec![0u8; length];
    reader
        .read_exact(&mut payload)
        .map_err(|e| fail(format!("chromedriver's answer to {method} {path}: {e}")))?;
    let payload = String::from_utf8_lossy(&payload);
    serde_json::from_str(&payload).map_err(|e| fail(format!("chromedriver said {payload:?}: {e}")))
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(fail)?
        .port())
}

/// chromedriver and one headless Chromium session.
pub struct Driver {
    port: u16,
    session: String,
    process: Child,
}

impl Driver {
    /// Start chromedriver and a headless Chromium of 1000×800.
    pub fn start() -> Result<Driver> {
        let port = free_port()?;
        let process = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            // Its own group: dropping the driver kills chromedriver and its browsers.
            .process_group(0)
            .spawn()
            .map_err(|e| {
                fail(format!(
                    "starting chromedriver: {e} (Debian: apt-get install chromium chromium-driver)"
                ))
            })?;
        // From here on, a failure drops the driver (and kills the group).
        let mut driver = Driver {
            port,
            session: String::new(),
            process,
        };
        let t = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            if t.elapsed() > Duration::from_secs(20) {
                return Err(fail("chromedriver did not listen within 20 s"));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let caps = json!({"capabilities": {"alwaysMatch": {"browserName": "chrome",
            "goog:chromeOptions": {"binary": CHROMIUM,
              "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1000,800",
                       "--disable-dev-shm-usage"]}}}});
        let r = http(port, "POST", "/session", Some(&caps))?;
        driver.session = r["value"]["sessionId"]
            .as_str()
            .ok_or_else(|| fail(format!("no WebDriver session: {r}")))?
            .to_string();
        Ok(driver)
    }

    /// chromedriver's process id (its process group's too).
    pub fn pid(&self) -> u32 {
        self.process.id()
    }

    pub fn cmd(&self, method: &str, tail: &str, body: Value) -> Result<Value> {
        let path = format!("/session/{}{tail}", self.session);
        let body = (method != "GET" && method != "DELETE").then_some(&body);
        let r = http(self.port, method, &path, body)?;
        if let Some(e) = r["value"].get("error") {
            return Err(fail(format!("{tail}: {e}: {}", r["value"]["message"])));
        }
        Ok(r["value"].clone())
    }

    pub fn goto(&self, url: &str) -> Result<()> {
        self.cmd("POST", "/url", json!({"url": url})).map(drop)
    }

    /// Run `script` in the current window; what it returns.
    pub fn js(&self, script: &str) -> Result<Value> {
        self.cmd(
            "POST",
            "/execute/sync",
            json!({"script": script, "args": []}),
        )
    }

    /// Open a new window; its handle.
    pub fn new_window(&self) -> Result<String> {
        let v = self.cmd("POST", "/window/new", json!({"type": "window"}))?;
        v["handle"]
            .as_str()
            .map(str::to_string)
            .ok_or_else(|| fail(format!("no window handle in {v}")))
    }

    /// The current window's handle.
    pub fn window(&self) -> Result<String> {
        let v = self.cmd("GET", "/window", json!({}))?;
        v.as_str()
            .map(str::to_string)
            .ok_or_else(|| fail(format!("no window handle in {v}")))
    }

    pub fn switch(&self, handle: &str) -> Result<()> {
        self.cmd("POST", "/window", json!({"handle": handle}))
            .map(drop)
    }

    /// Close the current window (switch to another one after).
    pub fn close(&self) -> Result<()> {
        self.cmd("DELETE", "/window", json!({})).map(drop)
    }

    pub fn refresh(&self) -> Result<()> {
        self.cmd("POST", "/refresh", json!({})).map(drop)
    }

    /// The current window as PNG, written to `path`.
    pub fn screenshot(&self, path: &Path) -> Result<()> {
        let b64 = self.cmd("GET", "/screenshot", json!({}))?;
        let png = base64(b64.as_str().unwrap_or_default());
        std::fs::write(path, png).map_err(|e| fail(format!("writing {}: {e}", path.display())))
    }

    /// Wait until `script` returns true; on timeout, an error naming `what` with the
    /// page's text.
    pub fn wait(&self, what: &str, timeout: Duration, script: &str) -> Result<()> {
        let t = Instant::now();
        loop {
            if self.js(script)? == json!(true) {
                return Ok(());
            }
            if t.elapsed() >= timeout {
                let text = self.js("return document.body ? document.body.innerText : ''")?;
                return Err(fail(format!(
                    "{what} did not happen within {timeout:?}; page: {text}"
                )));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let _ = http(
                self.port,
                "DELETE",
                &format!("/session/{}", self.session),
                None,
            );
        }
        // The whole group: chromedriver and the browser processes it started.
        let group = self.process.id() as libc::pid_t;
        // SAFETY: kill(2) with a negative pid signals the process group we created.
        unsafe {
            libc::kill(-group, libc::SIGKILL);
        }
        let _ = self.process.wait();
    }
}

/// Standard base64 (the screenshots' encoding) decoded.
pub fn base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let clean: Vec<u8> = s
        .bytes()
        .filter(|c| *c != b'=' && !c.is_ascii_whitespace())
        .collect();
    let mut out = Vec::with_capacity(clean.len() * 3 / 4);
    for chunk in clean.chunks(4) {
        let n = chunk.iter().enumerate().fold(0u32, |acc, (i, c)| {
            acc | (u32::from(val(*c)) << (18 - 6 * i))
        });
        out.extend_from_slice(&n.to_be_bytes()[1..chunk.len()]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_decodes_what_it_should() {
        assert_eq!(base64("aGVsbG8="), b"hello");
        assert_eq!(base64("aGk="), b"hi");
        assert_eq!(base64("YWJj"), b"abc");
    }
}
