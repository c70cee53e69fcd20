//! A rehearsal face for a study without a webcam: a video made from the frames the
//! venv's test-data packages ship, 2 s of a smiling face (single_face.mp4's last
//! frames) then 2 s of a fearful one (WolfgangLanger_Pexels.mp4 frames 188-200),
//! alternating, 10 frames a second, 480×360. Both expressions read above the
//! calibration's threshold with the default classifier, so a study with
//! `affect = "video:FILE"` passes its calibration by itself. With a no-face stretch,
//! each fearful face is followed by that many seconds of an empty grey frame (no face
//! to find: the study's no-face warning and hold). Made by the venv's Python with
//! OpenCV (`affectrl bench study` and the study's browser tests use it).

use anyhow::{bail, Context};
use std::path::Path;

const SCRIPT: &str = r#"
import sys, cv2
import numpy as np
from affectrl_face import testdata
out, seconds, empty = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
def frames(name, lo, hi):
    cap = cv2.VideoCapture(str(testdata.path(name))); got = []; i = 0
    while True:
        ok, f = cap.read()
        if not ok: break
        if lo <= i <= hi: got.append(f)
        i += 1
    return got
fear = frames("WolfgangLanger_Pexels.mp4", 188, 200)
happy = frames("single_face.mp4", 0, 10**6)[-13:]
assert fear and happy
w, h = 480, 360
def fit(f):
    fh, fw = f.shape[:2]; s = min(w / fw, h / fh)
    r = cv2.resize(f, (int(fw * s), int(fh * s)))
    return cv2.copyMakeBorder(r, 0, h - r.shape[0], 0, w - r.shape[1], cv2.BORDER_CONSTANT)
vw = cv2.VideoWriter(out, cv2.VideoWriter_fourcc(*"mp4v"), 10, (w, h))
grey = np.full((h, w, 3), 128, np.uint8)
n = 0
while n < seconds * 10:
    for src in (happy, fear):
        for k in range(20):
            vw.write(fit(src[k % len(src)])); n += 1
    for k in range(empty * 10):
        vw.write(grey); n += 1
vw.release()
"#;

/// Write the rehearsal video of `seconds` seconds to `out` (an `.mp4`).
pub fn make_faces_video(out: &Path, seconds: u32) -> anyhow::Result<()> {
    make_faces_video_with_empty(out, seconds, 0)
}

/// [`make_faces_video`] with `empty_s` seconds without a face after each fearful face.
pub fn make_faces_video_with_empty(out: &Path, seconds: u32, empty_s: u32) -> anyhow::Result<()> {
    let venv = affect_proc::live::find_venv(None).map_err(anyhow::Error::msg)?;
    let package = affect_proc::live::find_package_dir()
        .context("affect-proc/python (affectrl_face) not found")?;
    let o = std::process::Command::new(&venv.python)
        .env("PYTHONPATH", package)
        .args(["-c", SCRIPT])
        .arg(out)
        .arg(seconds.to_string())
        .arg(empty_s.to_string())
        .output()
        .with_context(|| format!("running {}", venv.python.display()))?;
    if !o.status.success() {
        bail!(
            "making the rehearsal video {}: {}",
            out.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
    }
    Ok(())
}
