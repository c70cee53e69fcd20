//! Publishing a study's live preview: with `AFFECTRL_AFFECT_PREVIEW` set (as
//! `affectrl study` does for its affect process) a live source's frame loop encodes each
//! classified frame ([`crate::live::PreviewSink`]) and this thread, with a node of its
//! own, publishes it on the session's `preview` service as a [`PreviewMsg`] written
//! into a loaned shared-memory sample.

use crate::live::{PreviewFrame, PreviewSink};
use affectrl_ipc::{self as ipc, IpcError, Session};
use affectrl_shared::study_messages::{PreviewMsg, PREVIEW_MAX_BYTES};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

/// The environment variable that turns the preview on (its value: the image width in
/// pixels, or empty for 320).
pub const PREVIEW_ENV: &str = "AFFECTRL_AFFECT_PREVIEW";

/// The preview thread; it ends when dropped.
pub struct PreviewPublisher {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl PreviewPublisher {
    /// The sink for the frame loop and the thread that publishes what it receives, if
    /// the environment asks for a preview.
    pub fn start_if_asked(
        session: &Session,
    ) -> Result<Option<(PreviewSink, PreviewPublisher)>, IpcError> {
        let Some(value) = std::env::var_os(PREVIEW_ENV) else {
            return Ok(None);
        };
        let width = match value.to_str().map(str::trim) {
            Some("") => 320,
            Some(v) => v.parse::<u32>().ok().filter(|w| (16..=1920).contains(w)).ok_or_else(|| {
                IpcError::Invalid(format!("{PREVIEW_ENV}={v}: expected an image width in pixels (16..=1920) or nothing"))
            })?,
            None => return Err(IpcError::Invalid(format!("{PREVIEW_ENV} is not UTF-8"))),
        };
        let (sink, rx) = PreviewSink::channel(width, 70);
        let stop = Arc::new(AtomicBool::new(false));
        let (session, flag) = (session.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("affectrl-preview".into())
            .spawn(move || {
                if let Err(e) = serve(&session, &rx, &flag) {
                    affectrl_ipc::say!("affect-proc: the preview stopped: {e}");
                }
            })
            .map_err(|e| IpcError::Invalid(format!("starting the preview thread: {e}")))?;
        Ok(Some((
            sink,
            PreviewPublisher {
                stop,
                thread: Some(thread),
            },
        )))
    }
}

impl Drop for PreviewPublisher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn serve(
    session: &Session,
    rx: &mpsc::Receiver<PreviewFrame>,
    stop: &AtomicBool,
) -> Result<(), IpcError> {
    let node = session.node("affect-preview")?;
    let service = ipc::preview_service(&node, session)?;
    let publisher = service
        .publisher_builder()
        .create()
        .map_err(ipc::err("creating the preview publisher"))?;
    while !stop.load(Ordering::Relaxed) && !ipc::stop_requested() {
        let frame = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(f) => f,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        if frame.jpeg.len() > PREVIEW_MAX_BYTES {
            continue;
        }
        let sample = publisher
            .loan_uninit()
            .map_err(ipc::err("loaning a preview sample"))?;
        let sample = sample.write_payload(PreviewMsg {
            frame: frame.frame,
            frame_ns: frame.frame_ns,
            publish_ns: 0,
            affect: frame.affect,
            face_box: frame.face_box,
            len: 0,
            width: frame.width,
            height: frame.height,
            jpeg: [0; PREVIEW_MAX_BYTES],
        });
        let mut sample = sample;
        let m = sample.payload_mut();
        m.jpeg[..frame.jpeg.len()].copy_from_slice(&frame.jpeg);
        m.len = frame.jpeg.len() as u32;
        m.publish_ns = ipc::monotonic_ns();
        sample.send().map_err(ipc::err("publishing a preview"))?;
    }
    Ok(())
}
