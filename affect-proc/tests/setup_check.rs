//! The setup check (`setup_check::run_check`) on real photos and a real video with the
//! embedded classifier: every frame reported in order with its box and reading, the
//! annotated frames written, the latency summary filled; bad input is one error.

mod common;
use affect_proc::live::LiveEnd;
use affect_proc::setup_check::{frame_line, run_check, summary_text};
use affect_proc::{LiveOptions, SourceSpec};
use affectrl_shared::messages::Expression;
use common::{image_dir, scratch, testdata};
use std::sync::{Mutex, MutexGuard};

/// A process runs one live source at a time: these tests take turns.
static LOCK: Mutex<()> = Mutex::new(());

fn lock() -> MutexGuard<'static, ()> {
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn a_folder_of_photos_is_read_frame_by_frame_with_boxes_and_annotated_copies() {
    let _turn = lock();
    let dir = image_dir(
        "check-photos",
        &["single_face.jpg", "grace_hopper.jpg", "astronaut.png"],
    );
    let out = scratch("check-annotated");
    let mut lines = Vec::new();
    let summary = run_check(
        &SourceSpec::Images(dir),
        &LiveOptions {
            annotate: Some(out.clone()),
            ..LiveOptions::default()
        },
        |s| {
            lines.push((
                s.affect.step,
                s.affect.dominant(),
                s.face_box,
                frame_line(s),
            ))
        },
    )
    .unwrap();
    assert_eq!(summary.end, LiveEnd::Finished);
    assert_eq!((summary.frames, summary.faces), (3, 3));
    let got: Vec<_> = lines.iter().map(|l| (l.0, l.1)).collect();
    assert_eq!(
        got,
        vec![
            (0, Expression::Happy),
            (1, Expression::Neutral),
            (2, Expression::Happy)
        ]
    );
    for (_, _, [x, y, w, h], line) in &lines {
        assert!(*w > 20 && *h > 20, "{line}");
        assert!(
            line.contains(&format!("face {w}x{h} at ({x},{y})")),
            "{line}"
        );
    }
    assert_eq!(summary.dominant[Expression::Happy as usize], 2);
    assert!(summary.detect.p50 > 0.0 && summary.total.max >= summary.total.p50);
    let text = summary_text(&summary);
    assert!(text.starts_with("3 frames in "), "{text}");
    assert!(text.contains("dominant: happy 2, neutral 1"), "{text}");
    for n in 0..3 {
        let f = out.join(format!("frame-{n:06}.jpg"));
        let len = std::fs::metadata(&f).map(|m| m.len()).unwrap_or(0);
        assert!(len > 1000, "{} missing or empty", f.display());
    }
}

#[test]
fn a_video_without_faces_reports_no_face_and_stops_after_max_frames() {
    let _turn = lock();
    let summary = run_check(
        &SourceSpec::Video(testdata("no_face.mp4")),
        &LiveOptions {
            max_frames: Some(10),
            ..LiveOptions::default()
        },
        |s| assert_eq!(s.face_box, [0; 4]),
    )
    .unwrap();
    assert_eq!((summary.frames, summary.faces), (10, 0));
    assert!(summary_text(&summary).contains("dominant: no face 10"));
}

#[test]
fn an_annotation_folder_that_cannot_be_written_ends_the_check_naming_it() {
    let _turn = lock();
    let dir = image_dir("check-one", &["single_face.jpg"]);
    let missing = scratch("check-gone").join("not-created");
    let summary = run_check(
        &SourceSpec::Images(dir),
        &LiveOptions {
            annotate: Some(missing.clone()),
            ..LiveOptions::default()
        },
        |_| {},
    )
    .unwrap();
    match &summary.end {
        LiveEnd::Failed(why) => assert!(why.contains(&missing.display().to_string()), "{why}"),
        other => panic!("expected a failure, got {other:?}"),
    }
    let e = run_check(
        &SourceSpec::Images(scratch("check-empty")),
        &LiveOptions::default(),
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("no image files"), "{e}");
}
