//! A page without a browser: a plain WebSocket client (std only, one thread) that
//! speaks to the study's gateway as a page does and renders nothing. The participant's
//! agrees to the consent, says it read the instructions and acknowledges every step it
//! is sent (`drawn`, at once); the experimenter's acknowledges every preview frame
//! (`shown`). `affectrl bench study --pages ws` opens these instead of Chromium: what
//! the gateway (and the preview frames, and the holds) cost the session without any
//! rendering.

use serde_json::{json, Value};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;
use thiserror::Error;

#[derive(Debug, Error)]
#[error("the {role} page client: {what}")]
pub struct WsPageError {
    role: &'static str,
    what: String,
}

/// Which page the client plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Participant,
    Experimenter,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Participant => "participant",
            Role::Experimenter => "experimenter",
        }
    }
}

/// One client on a thread of its own; it ends when dropped (or when the gateway closes
/// the connection).
pub struct WsPage {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<(), WsPageError>>>,
}

/// The host:port and token of a page URL the study printed
/// (`http://127.0.0.1:PORT/participant?t=TOKEN`).
fn host_and_token(url: &str) -> Option<(&str, &str)> {
    let rest = url.strip_prefix("http://")?;
    let (host, rest) = rest.split_once('/')?;
    let token = rest.split_once("?t=")?.1;
    Some((host, token.split('&').next()?))
}

impl WsPage {
    /// Connect as `role` to the gateway of the page URL `url`.
    pub fn open(url: &str, role: Role) -> Result<WsPage, WsPageError> {
        let fail = move |what: String| WsPageError {
            role: role.name(),
            what,
        };
        let (host, token) =
            host_and_token(url).ok_or_else(|| fail(format!("not a page URL: {url}")))?;
        let mut s =
            TcpStream::connect(host).map_err(|e| fail(format!("connecting to {host}: {e}")))?;
        write!(
            s,
            "GET /ws/{}?t={token} HTTP/1.1\r\nHost: {host}\r\nOrigin: http://{host}\r\n\
             Connection: Upgrade\r\nUpgrade: websocket\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
            role.name()
        )
        .map_err(|e| fail(format!("the upgrade: {e}")))?;
        let mut head = Vec::new();
        let mut byte = [0u8; 1];
        while !head.ends_with(b"\r\n\r\n") {
            s.read_exact(&mut byte)
                .map_err(|e| fail(format!("the upgrade's answer: {e}")))?;
            head.push(byte[0]);
        }
        let head = String::from_utf8_lossy(&head);
        if head.split(' ').nth(1) != Some("101") {
            return Err(fail(format!(
                "the gateway refused the WebSocket: {}",
                head.lines().next().unwrap_or_default()
            )));
        }
        // A short read timeout lets the loop see `stop`.
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .map_err(|e| fail(e.to_string()))?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name(format!("ws-{}", role.name()))
            .spawn(move || serve(s, role, &flag).map_err(fail))
            .map_err(|e| WsPageError {
                role: role.name(),
                what: format!("starting its thread: {e}"),
            })?;
        Ok(WsPage {
            stop,
            thread: Some(thread),
        })
    }

    /// Stop the client; the error that ended it early, if one did.
    pub fn close(mut self) -> Result<(), WsPageError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            _ => Ok(()),
        }
    }
}

impl Drop for WsPage {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A client's text frame (masked, with a zero mask, as RFC 6455 allows).
fn text_frame(payload: &[u8]) -> Vec<u8> {
    let mut f = vec![0x81];
    if payload.len() < 126 {
        f.push(0x80 | payload.len() as u8);
    } else {
        f.push(0x80 | 126);
        f.extend_from_slice(&(payload.len().min(u16::MAX as usize) as u16).to_be_bytes());
    }
    f.extend_from_slice(&[0, 0, 0, 0]);
    f.extend_from_slice(payload);
    f
}

/// Read exactly `buf.len()` bytes, retrying on the read timeout until `stop`; false if
/// stopped or the connection ended.
fn read_all(s: &mut TcpStream, buf: &mut [u8], stop: &AtomicBool) -> Result<bool, String> {
    let mut got = 0;
    while got < buf.len() {
        match s.read(&mut buf[got..]) {
            Ok(0) => return Ok(false),
            Ok(n) => got += n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                if stop.load(Ordering::Relaxed) {
                    return Ok(false);
                }
            }
            Err(e) => return Err(format!("reading: {e}")),
        }
    }
    Ok(true)
}

fn serve(mut s: TcpStream, role: Role, stop: &AtomicBool) -> Result<(), String> {
    let mut acked = None::<u64>;
    let (mut consented, mut read_instructions) = (false, false);
    let mut payload = Vec::new();
    let send = |s: &mut TcpStream, v: Value| {
        s.write_all(&text_frame(v.to_string().as_bytes()))
            .map_err(|e| format!("sending: {e}"))
    };
    loop {
        let mut h = [0u8; 2];
        if !read_all(&mut s, &mut h, stop)? {
            return Ok(());
        }
        let opcode = h[0] & 0x0f;
        let len = match h[1] & 0x7f {
            126 => {
                let mut b = [0u8; 2];
                if !read_all(&mut s, &mut b, stop)? {
                    return Ok(());
                }
                u64::from(u16::from_be_bytes(b))
            }
            127 => {
                let mut b = [0u8; 8];
                if !read_all(&mut s, &mut b, stop)? {
                    return Ok(());
                }
                u64::from_be_bytes(b)
            }
            n => u64::from(n),
        };
        if len > 16 << 20 {
            return Err(format!("a frame of {len} bytes"));
        }
        payload.resize(len as usize, 0);
        if !read_all(&mut s, &mut payload, stop)? {
            return Ok(());
        }
        match (opcode, role) {
            // Close.
            (0x8, _) => return Ok(()),
            (0x1, Role::Participant) => {
                let Ok(m) = serde_json::from_slice::<Value>(&payload) else {
                    return Err("a text frame that is not JSON".into());
                };
                if m["type"] != "state" {
                    continue;
                }
                match m["phase"].as_str() {
                    Some("consent") if !consented => {
                        consented = true;
                        send(&mut s, json!({"type": "action", "action": "consent"}))?;
                    }
                    Some("instructions") if !read_instructions => {
                        read_instructions = true;
                        send(
                            &mut s,
                            json!({"type": "action", "action": "instructions_done"}),
                        )?;
                    }
                    _ => {}
                }
                if let Some(t) = m["step"]["arrived_ns"].as_u64() {
                    if acked != Some(t) {
                        acked = Some(t);
                        send(&mut s, json!({"type": "drawn", "arrived_ns": t}))?;
                    }
                }
            }
            (0x2, Role::Experimenter) if payload.len() >= 16 => {
                let mut ns = [0u8; 8];
                ns.copy_from_slice(&payload[8..16]);
                let frame_ns = u64::from_le_bytes(ns);
                send(&mut s, json!({"type": "shown", "frame_ns": frame_ns}))?;
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_page_url_gives_the_host_and_the_token() {
        assert_eq!(
            host_and_token("http://127.0.0.1:4321/participant?t=abc123"),
            Some(("127.0.0.1:4321", "abc123"))
        );
        assert_eq!(host_and_token("https://x/participant?t=a"), None);
        assert_eq!(host_and_token("http://x/participant"), None);
    }
}
