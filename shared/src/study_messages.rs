//! The messages of a study with a person in the loop (`affectrl study`): the annotated
//! camera frames the affect process publishes for the experimenter's preview, and the
//! hold that keeps a session's agents between two steps (a pause, or a missing
//! participant). Plain `#[repr(C)]` data like [`crate::messages`]; receivers validate.

use crate::messages::Affect;
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Largest JPEG of a preview frame (a 320-pixel-wide annotated frame is 10-25 KB).
pub const PREVIEW_MAX_BYTES: usize = 96 * 1024;

/// Affect process → gateway (`preview` pub-sub service): one classified camera frame,
/// annotated (face box, dominant expression, a bar per expression) and JPEG-encoded.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("affectrl::PreviewMsg")]
pub struct PreviewMsg {
    /// Frame number from the source (from 0).
    pub frame: u64,
    /// CLOCK_MONOTONIC ns when the frame was in hand (read).
    pub frame_ns: u64,
    /// CLOCK_MONOTONIC ns when the JPEG was ready (published).
    pub publish_ns: u64,
    /// What the classifier read (`face` 0: no face in the frame).
    pub affect: Affect,
    /// The face box in the encoded image's pixels: x, y, width, height.
    pub face_box: [u16; 4],
    /// Bytes of `jpeg` in use.
    pub len: u32,
    pub width: u16,
    pub height: u16,
    pub jpeg: [u8; PREVIEW_MAX_BYTES],
}

impl PreviewMsg {
    /// The encoded image, if the message is well formed.
    pub fn validate(&self) -> Result<&[u8], String> {
        let len = self.len as usize;
        if !(4..=PREVIEW_MAX_BYTES).contains(&len) {
            return Err(format!("JPEG length {len} not in 4..={PREVIEW_MAX_BYTES}"));
        }
        if self.jpeg[0..2] != [0xFF, 0xD8] {
            return Err("not a JPEG (no start-of-image marker)".into());
        }
        self.affect.validate()?;
        Ok(&self.jpeg[..len])
    }
}

/// Why a session is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum HoldKind {
    /// The agents go on.
    #[default]
    Release = 0,
    /// The experimenter paused the session.
    Pause = 1,
    /// No participant page is connected during a paced social step.
    NoParticipant = 2,
    /// No face was seen for too long during a paced social step.
    NoFace = 3,
}

impl HoldKind {
    pub const ALL: [HoldKind; 4] = [
        HoldKind::Release,
        HoldKind::Pause,
        HoldKind::NoParticipant,
        HoldKind::NoFace,
    ];

    pub fn from_u8(v: u8) -> Option<HoldKind> {
        HoldKind::ALL.into_iter().find(|k| *k as u8 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            HoldKind::Release => "release",
            HoldKind::Pause => "pause",
            HoldKind::NoParticipant => "no participant",
            HoldKind::NoFace => "no face",
        }
    }
}

/// Gateway → agent processes (`hold` pub-sub service, with history): the newest says
/// whether the agents may take their next step. An agent that joins late reads the
/// newest from the history.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::HoldMsg")]
pub struct HoldMsg {
    /// Strictly increasing per sender.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when it was sent.
    pub sent_ns: u64,
    /// A [`HoldKind`].
    pub kind: u8,
    pub _pad: [u8; 7],
}

impl HoldMsg {
    pub fn validate(&self) -> Result<HoldKind, String> {
        HoldKind::from_u8(self.kind).ok_or_else(|| format!("unknown hold kind {}", self.kind))
    }
}

/// Gateway → affect process (`affect/preview-pace` pub-sub service, with history): the
/// least time between two preview frames anybody will be shown. While the robot explores
/// the gateway forwards one preview a second, so encoding every camera frame would only
/// take CPU from the session; 0 asks for every frame. Without a gateway (no publisher)
/// the affect process previews every frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("affectrl::PreviewPaceMsg")]
pub struct PreviewPaceMsg {
    /// Strictly increasing per sender.
    pub seq: u64,
    /// CLOCK_MONOTONIC ns when it was sent.
    pub sent_ns: u64,
    /// Least milliseconds between two previews (0: every frame).
    pub every_ms: u32,
    pub _pad: [u8; 4],
}

/// The longest pace a [`PreviewPaceMsg`] may ask for.
pub const PREVIEW_PACE_MAX_MS: u32 = 60_000;

impl PreviewPaceMsg {
    /// The pace asked for, or why the message is malformed.
    pub fn validate(&self) -> Result<std::time::Duration, String> {
        if self.every_ms > PREVIEW_PACE_MAX_MS {
            return Err(format!(
                "preview pace {} ms: at most {PREVIEW_PACE_MAX_MS} ms",
                self.every_ms
            ));
        }
        Ok(std::time::Duration::from_millis(u64::from(self.every_ms)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, size_of};

    #[test]
    fn preview_and_hold_have_no_implicit_padding() {
        let fields = 3 * 8 + size_of::<Affect>() + 8 + 4 + 2 + 2 + PREVIEW_MAX_BYTES;
        assert_eq!(size_of::<PreviewMsg>(), fields);
        assert_eq!(align_of::<PreviewMsg>(), 8);
        assert_eq!(size_of::<HoldMsg>(), 24);
        assert_eq!(size_of::<PreviewPaceMsg>(), 24);
    }

    #[test]
    fn a_preview_that_is_not_a_jpeg_is_refused() {
        let mut m = PreviewMsg {
            frame: 0,
            frame_ns: 0,
            publish_ns: 0,
            affect: Affect::default(),
            face_box: [0; 4],
            len: 10,
            width: 1,
            height: 1,
            jpeg: [0; PREVIEW_MAX_BYTES],
        };
        assert!(m.validate().unwrap_err().contains("not a JPEG"));
        m.jpeg[0] = 0xFF;
        m.jpeg[1] = 0xD8;
        assert_eq!(m.validate().unwrap().len(), 10);
        m.len = PREVIEW_MAX_BYTES as u32 + 1;
        assert!(m.validate().is_err());
    }

    #[test]
    fn an_unknown_hold_kind_is_refused() {
        let m = HoldMsg {
            kind: 9,
            ..Default::default()
        };
        assert!(m.validate().is_err());
        for k in HoldKind::ALL {
            assert_eq!(HoldKind::from_u8(k as u8), Some(k));
        }
    }

    #[test]
    fn a_preview_pace_over_a_minute_is_refused() {
        let mut m = PreviewPaceMsg {
            every_ms: 500,
            ..Default::default()
        };
        assert_eq!(m.validate().unwrap(), std::time::Duration::from_millis(500));
        m.every_ms = PREVIEW_PACE_MAX_MS + 1;
        assert!(m.validate().unwrap_err().contains("at most"));
    }
}
