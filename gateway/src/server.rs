//! The HTTP side: one `Router`; every request carries the token (`?t=TOKEN`), else 403;
//! the pages and their script and style are compiled into the binary (`include_str!`),
//! so no part of a URL ever reaches the file system. Each WebSocket is a task of its
//! own: one `tokio::select!` loop over the page's messages, the snapshots and the
//! camera previews (the experimenter's all of them, the participant's those of the
//! calibration); either side ending ends it. A WebSocket upgrade must
//! come from a page of this gateway (its `Origin` names the host the request was sent
//! to). A message from a page larger than [`crate::MAX_CLIENT_MESSAGE`], not JSON, or
//! of an unknown type is rejected and counted, and the connection goes on.

use crate::protocol::{emit, Event};
use crate::AppState;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use serde::Deserialize;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

const PARTICIPANT_HTML: &str = include_str!("../static/participant.html");
const EXPERIMENTER_HTML: &str = include_str!("../static/experimenter.html");
const COMMON_JS: &str = include_str!("../static/common.js");
const STYLE_CSS: &str = include_str!("../static/style.css");

#[derive(Deserialize)]
pub struct TokenQuery {
    t: Option<String>,
}

fn authorised(state: &AppState, q: &TokenQuery) -> bool {
    q.t.as_deref()
        .is_some_and(|t| crate::token_matches(t, &state.token))
}

fn refused() -> Response {
    (StatusCode::FORBIDDEN, "wrong or missing token\n").into_response()
}

/// The gateway's routes.
pub fn router(state: Arc<AppState>) -> Router {
    Router::new()
        .route("/", get(index))
        .route("/participant", get(participant))
        .route("/experimenter", get(experimenter))
        .route("/common.js", get(common_js))
        .route("/style.css", get(style_css))
        .route("/ws/participant", get(ws_participant))
        .route("/ws/experimenter", get(ws_experimenter))
        .fallback(|| async { (StatusCode::NOT_FOUND, "not found\n") })
        .with_state(state)
}

async fn index(State(s): State<Arc<AppState>>, Query(q): Query<TokenQuery>) -> Response {
    if !authorised(&s, &q) {
        return refused();
    }
    let t = &s.token;
    Html(format!(
        "<!doctype html><meta charset=utf-8><title>affectrl study</title>\
         <p><a href=\"/participant?t={t}\">participant</a> · <a href=\"/experimenter?t={t}\">experimenter</a>"
    ))
    .into_response()
}

async fn participant(State(s): State<Arc<AppState>>, Query(q): Query<TokenQuery>) -> Response {
    if !authorised(&s, &q) {
        return refused();
    }
    page(PARTICIPANT_HTML)
}

async fn experimenter(State(s): State<Arc<AppState>>, Query(q): Query<TokenQuery>) -> Response {
    if !authorised(&s, &q) {
        return refused();
    }
    page(EXPERIMENTER_HTML)
}

fn page(html: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-store"),
            (header::REFERRER_POLICY, "no-referrer"),
        ],
        html,
    )
        .into_response()
}

async fn common_js(State(s): State<Arc<AppState>>, Query(q): Query<TokenQuery>) -> Response {
    if !authorised(&s, &q) {
        return refused();
    }
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        COMMON_JS,
    )
        .into_response()
}

async fn style_css(State(s): State<Arc<AppState>>, Query(q): Query<TokenQuery>) -> Response {
    if !authorised(&s, &q) {
        return refused();
    }
    (
        [(header::CONTENT_TYPE, "text/css; charset=utf-8")],
        STYLE_CSS,
    )
        .into_response()
}

/// The `Origin` of a WebSocket upgrade must be this gateway as the browser reached it.
fn origin_ok(headers: &HeaderMap) -> bool {
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    let origin = headers.get(header::ORIGIN).and_then(|h| h.to_str().ok());
    match (host, origin) {
        (Some(h), Some(o)) => o == format!("http://{h}"),
        _ => false,
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Role {
    Participant,
    Experimenter,
}

async fn ws_participant(
    State(s): State<Arc<AppState>>,
    Query(q): Query<TokenQuery>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Response {
    upgrade(s, q, headers, ws, Role::Participant)
}

async fn ws_experimenter(
    State(s): State<Arc<AppState>>,
    Query(q): Query<TokenQuery>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Response {
    upgrade(s, q, headers, ws, Role::Experimenter)
}

fn upgrade(
    s: Arc<AppState>,
    q: TokenQuery,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
    role: Role,
) -> Response {
    if !authorised(&s, &q) {
        return refused();
    }
    if !origin_ok(&headers) {
        s.reject();
        return (StatusCode::FORBIDDEN, "cross-origin WebSocket refused\n").into_response();
    }
    ws.max_message_size(crate::MAX_CLIENT_MESSAGE)
        .max_frame_size(crate::MAX_CLIENT_MESSAGE)
        .on_upgrade(move |socket| serve_socket(socket, s, role))
}

/// What a page may send.
#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum ClientMsg {
    /// A participant's step through the flow (`consent`, `instructions_done`, `continue`).
    Action {
        action: String,
    },
    /// The page drew the step that reached the gateway at `arrived_ns`.
    Drawn {
        arrived_ns: u64,
    },
    /// The page showed the preview of the frame in hand at `frame_ns`.
    Shown {
        frame_ns: u64,
    },
    Pause,
    Resume,
    Abort,
}

async fn serve_socket(socket: WebSocket, s: Arc<AppState>, role: Role) {
    let counter = match role {
        Role::Participant => &s.participants,
        Role::Experimenter => &s.experimenters,
    };
    // Subscribed before counted: what is sent once the page counts reaches it.
    let mut texts = s.text.subscribe();
    // The experimenter sees every preview; the participant only the calibration's.
    let mut previews = match role {
        Role::Experimenter => s.preview.subscribe(),
        Role::Participant => s.self_view.subscribe(),
    };
    if counter.fetch_add(1, Ordering::SeqCst) == 0 && role == Role::Participant {
        emit(&Event::ParticipantConnected);
    }
    let mut socket = socket;
    // The current state at once: a reloaded page shows where the study is.
    let world = s.world.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let snap = s.snapshot.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let mut ok = true;
    if let Some(w) = world {
        ok = socket.send(Message::Text(w.into())).await.is_ok();
    }
    ok = ok && socket.send(Message::Text(snap.into())).await.is_ok();
    while ok && !s.quit.load(Ordering::Relaxed) {
        tokio::select! {
            m = socket.recv() => match m {
                Some(Ok(Message::Text(t))) => handle(&s, role, t.as_str()),
                Some(Ok(Message::Binary(_))) => s.reject(),
                Some(Ok(Message::Close(_))) | None => break,
                Some(Ok(_)) => {}
                // Too large or not a valid frame: counted; the socket is then unusable.
                Some(Err(_)) => {
                    s.reject();
                    break;
                }
            },
            t = texts.recv() => match t {
                Ok((t, to)) => {
                    if to == crate::Audience::All || role == Role::Participant {
                        ok = socket.send(Message::Text(t.as_ref().into())).await.is_ok();
                    }
                }
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                Err(_) => break,
            },
            // Wakes the loop now and then so it sees the gateway's end.
            _ = tokio::time::sleep(std::time::Duration::from_millis(250)) => {}
            p = previews.recv() => match p {
                Ok(p) => ok = socket.send(Message::Binary(p.to_vec().into())).await.is_ok(),
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                Err(_) => break,
            },
        }
    }
    if counter.fetch_sub(1, Ordering::SeqCst) == 1 && role == Role::Participant {
        emit(&Event::ParticipantDisconnected);
    }
}

fn handle(s: &AppState, role: Role, text: &str) {
    if text.len() > crate::MAX_CLIENT_MESSAGE {
        s.reject();
        return;
    }
    let Ok(msg) = serde_json::from_str::<ClientMsg>(text) else {
        s.reject();
        return;
    };
    let now_ns = affectrl_ipc::monotonic_ns();
    match (role, msg) {
        (Role::Participant, ClientMsg::Action { action }) => {
            let mut flow = s.flow.lock().unwrap_or_else(|p| p.into_inner());
            if !flow.act(&action, Instant::now())
                && !["consent", "instructions_done", "continue"].contains(&action.as_str())
            {
                s.reject();
            }
        }
        (Role::Participant, ClientMsg::Drawn { arrived_ns }) => {
            if arrived_ns <= now_ns && now_ns - arrived_ns < 10_000_000_000 {
                let mut l = s.latency.lock().unwrap_or_else(|p| p.into_inner());
                if l.step_to_drawn_ns.len() < 1_000_000 {
                    l.step_to_drawn_ns.push(now_ns - arrived_ns);
                }
            }
        }
        (Role::Experimenter, ClientMsg::Shown { frame_ns }) => {
            if frame_ns <= now_ns && now_ns - frame_ns < 10_000_000_000 {
                let mut l = s.latency.lock().unwrap_or_else(|p| p.into_inner());
                if l.frame_to_shown_ns.len() < 1_000_000 {
                    l.frame_to_shown_ns.push(now_ns - frame_ns);
                }
            }
        }
        (Role::Experimenter, ClientMsg::Pause) => {
            if !s.paused.swap(true, Ordering::SeqCst) {
                emit(&Event::Pause);
            }
        }
        (Role::Experimenter, ClientMsg::Resume) => {
            if s.paused.swap(false, Ordering::SeqCst) {
                emit(&Event::Resume);
            }
        }
        (Role::Experimenter, ClientMsg::Abort) => emit(&Event::Abort),
        // A message of the other page's kind.
        _ => s.reject(),
    }
}

#[cfg(test)]
mod tests {
    //! The router served on a real socket (tokio on a thread of its own), spoken to
    //! with plain HTTP/1.1 and hand-made WebSocket frames.
    use super::*;
    use crate::Plan;
    use std::io::{Read, Write};
    use std::net::{SocketAddr, TcpStream};
    use std::time::Duration;

    const TOKEN: &str = "0123456789abcdef0123456789abcdef";

    fn serve() -> (Arc<AppState>, SocketAddr) {
        let state = AppState::new(TOKEN.into(), Plan::default());
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        listener.set_nonblocking(true).unwrap();
        let addr = listener.local_addr().unwrap();
        let s = state.clone();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_io()
                .enable_time()
                .build()
                .unwrap();
            rt.block_on(async move {
                let l = tokio::net::TcpListener::from_std(listener).unwrap();
                axum::serve(l, router(s)).await.unwrap();
            });
        });
        (state, addr)
    }

    /// Send `head` (request line and headers, without the blank line); the status code
    /// and the open stream.
    fn request(addr: SocketAddr, head: &str) -> (u16, TcpStream) {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        write!(s, "{head}\r\nHost: {addr}\r\n\r\n").unwrap();
        let mut got = Vec::new();
        let mut byte = [0u8; 1];
        while !got.ends_with(b"\r\n\r\n") {
            assert_eq!(s.read(&mut byte).unwrap(), 1, "the gateway hung up");
            got.push(byte[0]);
        }
        let text = String::from_utf8_lossy(&got);
        let code = text.split(' ').nth(1).unwrap().parse().unwrap();
        (code, s)
    }

    fn get(addr: SocketAddr, path: &str) -> u16 {
        request(addr, &format!("GET {path} HTTP/1.1\r\nConnection: close")).0
    }

    fn upgrade(addr: SocketAddr, role: &str, origin: Option<&str>) -> (u16, TcpStream) {
        upgrade_with(addr, role, origin, TOKEN)
    }

    fn upgrade_with(
        addr: SocketAddr,
        role: &str,
        origin: Option<&str>,
        token: &str,
    ) -> (u16, TcpStream) {
        let origin = origin.map_or(String::new(), |o| format!("\r\nOrigin: {o}"));
        request(
            addr,
            &format!(
                "GET /ws/{role}?t={token} HTTP/1.1\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n\
                 Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ=={origin}"
            ),
        )
    }

    /// A client's text frame (masked, with a zero mask).
    fn text_frame(payload: &[u8]) -> Vec<u8> {
        let mut f = vec![0x81];
        if payload.len() < 126 {
            f.push(0x80 | payload.len() as u8);
        } else {
            f.push(0x80 | 126);
            f.extend_from_slice(&(payload.len() as u16).to_be_bytes());
        }
        f.extend_from_slice(&[0, 0, 0, 0]);
        f.extend_from_slice(payload);
        f
    }

    fn wait_for(what: &str, f: impl Fn() -> bool) {
        let t = std::time::Instant::now();
        while !f() {
            assert!(t.elapsed() < Duration::from_secs(10), "{what}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn every_page_needs_the_token_and_no_url_reaches_the_file_system() {
        let (_, addr) = serve();
        for path in [
            "/",
            "/participant",
            "/experimenter",
            "/common.js",
            "/style.css",
        ] {
            assert_eq!(get(addr, path), 403, "{path} without a token");
            assert_eq!(
                get(addr, &format!("{path}?t=0123456789abcdef0123456789abcdee")),
                403,
                "{path} with a wrong token"
            );
            assert_eq!(get(addr, &format!("{path}?t={TOKEN}")), 200, "{path}");
        }
        for path in [
            "/static/participant.html",
            "/../Cargo.toml",
            "/participant/../../Cargo.toml",
            "/src/server.rs",
        ] {
            assert_eq!(get(addr, &format!("{path}?t={TOKEN}")), 404, "{path}");
        }
        let origin = format!("http://{addr}");
        for role in ["participant", "experimenter"] {
            assert_eq!(
                upgrade_with(addr, role, Some(&origin), "wrong").0,
                403,
                "a {role} WebSocket with a wrong token"
            );
        }
    }

    #[test]
    fn a_websocket_from_another_origin_is_refused_and_counted() {
        let (state, addr) = serve();
        assert_eq!(
            upgrade(addr, "participant", Some("http://evil.example")).0,
            403
        );
        assert_eq!(upgrade(addr, "experimenter", None).0, 403);
        assert_eq!(state.rejected.load(Ordering::Relaxed), 2);
        assert_eq!(
            upgrade(addr, "participant", Some(&format!("http://{addr}"))).0,
            101
        );
    }

    #[test]
    fn bad_page_messages_are_counted_and_the_gateway_goes_on() {
        let (state, addr) = serve();
        let origin = format!("http://{addr}");
        let (code, mut ws) = upgrade(addr, "experimenter", Some(&origin));
        assert_eq!(code, 101);
        let rejected = || state.rejected.load(Ordering::Relaxed);
        // Not JSON; an unknown type; a participant's message on the experimenter's page.
        for (n, bad) in [
            &b"not json"[..],
            br#"{"type":"shutdown"}"#,
            br#"{"type":"action","action":"consent"}"#,
        ]
        .into_iter()
        .enumerate()
        {
            ws.write_all(&text_frame(bad)).unwrap();
            wait_for("a bad message counted", || rejected() == n as u64 + 1);
        }
        // The same connection still works.
        ws.write_all(&text_frame(br#"{"type":"pause"}"#)).unwrap();
        wait_for("the pause taken", || state.paused.load(Ordering::Relaxed));
        // Too large: counted, that connection ends, the gateway serves on.
        let big = format!(r#"{{"type":"resume","pad":"{}"}}"#, "x".repeat(2000));
        ws.write_all(&text_frame(big.as_bytes())).unwrap();
        wait_for("the oversized message counted", || rejected() == 4);
        assert!(
            state.paused.load(Ordering::Relaxed),
            "the oversized resume was obeyed"
        );
        assert_eq!(get(addr, &format!("/participant?t={TOKEN}")), 200);
        let (code, mut ws) = upgrade(addr, "experimenter", Some(&origin));
        assert_eq!(code, 101);
        ws.write_all(&text_frame(br#"{"type":"resume"}"#)).unwrap();
        wait_for("the resume taken", || !state.paused.load(Ordering::Relaxed));
    }
}
