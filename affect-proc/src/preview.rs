//! Publishing a study's live preview: with `AFFECTRL_AFFECT_PREVIEW` set (as
//! `affectrl study` does for its affect process) a live source's frame loop encodes each
//! classified frame ([`crate::live::PreviewSink`]) and this thread, with a node of its
//! own, publishes it on the session's `preview` service as a [`PreviewMsg`] written
//! into a loaned shared-memory sample. It also reads the gateway's newest
//! [`PreviewPaceMsg`] (`affect/preview-pace`) and passes its pace to the frame loop,
//! which then draws and encodes only the frames a page will be shown.

use crate::live::{PreviewFrame, PreviewPace, PreviewSink};
use affectrl_ipc::{self as ipc, IpcError, Session};
#[cfg(test)]
use affectrl_shared::study_messages::PREVIEW_PACE_MAX_MS;
use affectrl_shared::study_messages::{PreviewMsg, PreviewPaceMsg, PREVIEW_MAX_BYTES};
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
        Self::start(session, width).map(Some)
    }

    /// The sink for the frame loop (images `width` pixels wide) and the thread that
    /// publishes what it receives on `session`'s `preview` service.
    pub fn start(
        session: &Session,
        width: u32,
    ) -> Result<(PreviewSink, PreviewPublisher), IpcError> {
        let (sink, rx) = PreviewSink::channel(width, 70);
        let stop = Arc::new(AtomicBool::new(false));
        let (session, flag, pace) = (session.clone(), stop.clone(), sink.pace().clone());
        let thread = std::thread::Builder::new()
            .name("affectrl-preview".into())
            .spawn(move || {
                match serve(&session, &rx, &pace, &flag) {
                    Ok(published) => affectrl_ipc::say!(
                        "affect-proc: preview: {published} frames published, {} without a preview (none was due)",
                        pace.skipped()
                    ),
                    Err(e) => affectrl_ipc::say!("affect-proc: the preview stopped: {e}"),
                }
            })
            .map_err(|e| IpcError::Invalid(format!("starting the preview thread: {e}")))?;
        Ok((
            sink,
            PreviewPublisher {
                stop,
                thread: Some(thread),
            },
        ))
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

/// Publish what the frame loop hands over until stopped; returns how many previews
/// were published.
fn serve(
    session: &Session,
    rx: &mpsc::Receiver<PreviewFrame>,
    pace: &PreviewPace,
    stop: &AtomicBool,
) -> Result<u64, IpcError> {
    let node = session.node("affect-preview")?;
    let service = ipc::preview_service(&node, session)?;
    let publisher = service
        .publisher_builder()
        .create()
        .map_err(ipc::err("creating the preview publisher"))?;
    // The pace only saves work: without it (it cannot be read) every frame gets a
    // preview, and the previews, which the gateway's calibration and face check read,
    // go on.
    let pace_port = ipc::preview_pace_service(&node, session).and_then(|service| {
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(ipc::err("subscribing to the preview pace"))?;
        Ok((subscriber, service))
    });
    let mut pace_in = match pace_port {
        Ok(port) => Some(port),
        Err(e) => {
            affectrl_ipc::say!("affect-proc: {e}; a preview for every frame");
            None
        }
    };
    let mut published = 0u64;
    let mut warned = false;
    while !stop.load(Ordering::Relaxed) && !ipc::stop_requested() {
        // The newest pace first: a page that is shown every frame again (the robot
        // stopped exploring) waits at most this loop's timeout for its next preview.
        while let Some((subscriber, _)) = &pace_in {
            let sample = match subscriber.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => break,
                Err(e) => {
                    affectrl_ipc::say!(
                        "affect-proc: reading the preview pace: {e:?}; a preview for every frame from now on"
                    );
                    pace.set_every(Duration::ZERO);
                    pace_in = None;
                    break;
                }
            };
            let m: PreviewPaceMsg = *sample;
            match m.validate() {
                Ok(every) => pace.set_every(every),
                Err(why) if !warned => {
                    warned = true;
                    affectrl_ipc::say!(
                        "affect-proc: preview pace {}: {why}; ignored (later ones not shown)",
                        m.seq
                    );
                }
                Err(_) => {}
            }
        }
        let frame = match rx.recv_timeout(Duration::from_millis(50)) {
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
        published += 1;
    }
    Ok(published)
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::port::update_connections::UpdateConnections;
    use std::time::Instant;

    /// Wait (at most 5 s) until the sink's pace is `every`, the publisher looking for
    /// new subscribers meanwhile (as the gateway does every half second).
    fn wait_for_pace(
        sink: &PreviewSink,
        gateway: &impl UpdateConnections,
        every: Duration,
    ) -> Duration {
        let start = Instant::now();
        while sink.pace().every() != every && start.elapsed() < Duration::from_secs(5) {
            gateway.update_connections().unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        sink.pace().every()
    }

    #[test]
    fn the_gateways_pace_reaches_the_frame_loop_over_iceoryx2_and_a_bad_one_is_ignored() {
        let session = Session::new(&format!("pace{}", std::process::id() % 100_000)).unwrap();
        session.create_dir().unwrap();
        // The gateway's side: a publisher on the pace service, the newest kept.
        let node = session.node("test-gateway").unwrap();
        let service = ipc::preview_pace_service(&node, &session).unwrap();
        let gateway = service.publisher_builder().create().unwrap();
        let send = |seq: u64, every_ms: u32| {
            gateway
                .send_copy(PreviewPaceMsg {
                    seq,
                    sent_ns: ipc::monotonic_ns(),
                    every_ms,
                    _pad: [0; 4],
                })
                .unwrap();
        };
        // Sent before the affect process subscribes: read from the history.
        send(1, 500);
        let (sink, publisher) = PreviewPublisher::start(&session, 320).unwrap();
        assert_eq!(
            sink.pace().every(),
            Duration::ZERO,
            "every frame before any pace is read"
        );
        assert_eq!(
            wait_for_pace(&sink, &gateway, Duration::from_millis(500)),
            Duration::from_millis(500)
        );
        // A pace over a minute is refused and the last good one stays.
        send(2, PREVIEW_PACE_MAX_MS + 1);
        send(3, 0);
        assert_eq!(
            wait_for_pace(&sink, &gateway, Duration::ZERO),
            Duration::ZERO
        );
        send(4, PREVIEW_PACE_MAX_MS + 1);
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(sink.pace().every(), Duration::ZERO);
        drop(publisher);
        drop(gateway);
        drop(service);
        drop(node);
        ipc::remove_session(&session).unwrap();
    }
}
