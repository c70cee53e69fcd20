//! The `faces:DIR` source with the real embedded classifier on face sets built from
//! the packages' real images (`make_face_set.py`): what it reports is what the
//! classifier reads on the image drawn, every image is read once per process, and a
//! bad set is one clear error.

mod common;
use affect_proc::faces::{FaceSet, CLASSES, NO_FACE};
use affect_proc::{AffectSource, LiveOptions, LiveSource, SourceOpener, SourceSpec};
use affectrl_shared::config::Config;
use affectrl_shared::messages::{Expression, PoseMsg, View};
use affectrl_shared::{CellPos, Map};
use common::{face_set, testdata};
use std::sync::{Arc, Mutex, MutexGuard};

/// One process runs one Python job at a time (a live source or a set's reading):
/// these tests take turns.
static LOCK: Mutex<()> = Mutex::new(());

fn lock() -> MutexGuard<'static, ()> {
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// Out of E into G (happy), out of E into another path cell (fear), back into E from
/// there (judged by the configured rule), repeated; on the config's map.
fn views(c: &Config, n: u32) -> Vec<View> {
    let map = c.map().unwrap();
    let size = c.world.cell_size;
    let oracle = affect_proc::source_opener::oracle(c).unwrap();
    let e = map.social_cells()[0];
    let g = oracle.good_exit(e).unwrap();
    let other = Map::neighbours4(e)
        .into_iter()
        .find(|&p| p != g && !map.cell(p).is_wall())
        .unwrap();
    let centre = |p: CellPos| PoseMsg {
        x: (p.col as f32 + 0.5) * size,
        y: (p.row as f32 + 0.5) * size,
        heading: 0,
        _pad: [0; 3],
    };
    (0..n)
        .map(|i| {
            let (from, to) = [(e, g), (e, other), (other, e)][(i % 3) as usize];
            View {
                seq: u64::from(i) + 1,
                trial: 1,
                step: i,
                before: centre(from),
                after: centre(to),
                social_on: 1,
                ..Default::default()
            }
        })
        .collect()
}

/// What the configured oracle intends on `views`.
fn intended(c: &Config, views: &[View]) -> Vec<Expression> {
    let oracle = affect_proc::source_opener::oracle(c).unwrap();
    let size = c.world.cell_size;
    views
        .iter()
        .map(|v| {
            oracle
                .judge(v.before.cell(size), v.after.cell(size))
                .unwrap()
        })
        .collect()
}

#[test]
fn an_easy_set_reads_as_intended_and_answers_carry_the_classifiers_reading() {
    let _turn = lock();
    let dir = face_set("easy", 0.0, 5, 1);
    let set = FaceSet::cached(&dir, &LiveOptions::default()).unwrap();
    // Difficulty 0 (mirror flips only): the classifier reads every image as intended.
    let confusion = set.confusion();
    assert_eq!(confusion.total(), 15);
    assert_eq!(confusion.correct(), 15, "{confusion:?}");
    assert!(set.classify_s > 0.0);
    // A second open shares the set (classified once per process).
    let again = FaceSet::cached(&dir, &LiveOptions::default()).unwrap();
    assert!(Arc::ptr_eq(&set, &again));

    let mut c = Config::default();
    c.affect.source = SourceSpec::Faces(dir.clone());
    let mut source = SourceOpener::for_config(&c)
        .open(&c, 0, &LiveOptions::default())
        .unwrap();
    let views = views(&c, 60);
    let want = intended(&c, &views);
    let all: Vec<_> = views.iter().map(|v| source.observe(v)).collect();
    for (i, a) in all.iter().enumerate() {
        let a = a.expect("every view crosses the border of E");
        let class = CLASSES.iter().position(|&e| e == want[i]).unwrap();
        // The answer is the reading of one of the class's images.
        assert!(
            set.readings(class)
                .iter()
                .any(|r| r.face && r.intensities == a.intensities),
            "view {i}: {:?} is no reading of class {}",
            a.intensities,
            CLASSES[class].name()
        );
        assert_eq!(a.dominant(), CLASSES[class]);
    }
    let tally = source.faces_tally().unwrap();
    assert_eq!(tally.critical.total(), 60);
    assert_eq!(tally.critical.correct(), 60);
}

#[test]
fn a_hard_set_carries_the_classifiers_errors() {
    let _turn = lock();
    let dir = face_set("hard", 1.0, 6, 1);
    let set = FaceSet::cached(&dir, &LiveOptions::default()).unwrap();
    let confusion = set.confusion();
    assert!(confusion.correct() < confusion.total() / 2, "{confusion:?}");
    // Most of the hardest images show no face the Haar cascade finds.
    let no_face: u64 = confusion.counts.iter().map(|r| r[NO_FACE]).sum();
    assert!(no_face > 0, "{confusion:?}");
    let mut c = Config::default();
    c.affect.source = SourceSpec::Faces(dir.clone());
    let mut source = SourceOpener::for_config(&c)
        .open(&c, 2, &LiveOptions::default())
        .unwrap();
    let views = views(&c, 90);
    let want = intended(&c, &views);
    let wrong = views
        .iter()
        .zip(&want)
        .filter(|(v, &e)| source.observe(v).unwrap().dominant() != e)
        .count();
    assert!(wrong > 20, "{wrong} of 90 read wrongly");
}

#[test]
fn a_broken_image_in_a_set_is_one_error_naming_it() {
    let _turn = lock();
    let dir = face_set("broken", 0.0, 1, 1);
    std::fs::write(dir.join("fear").join("zz-broken.png"), b"not a png").unwrap();
    let e = FaceSet::cached(&dir, &LiveOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with(&format!("affect source 'faces:{}'", dir.display()))
            && e.contains("zz-broken.png: not a readable image"),
        "{e}"
    );
    assert!(!e.contains('\n'), "{e}");
}

#[test]
fn a_set_cannot_be_read_while_a_live_source_runs() {
    let _turn = lock();
    let dir = face_set("busy", 0.0, 1, 1);
    let video = testdata("single_face.mp4");
    let live = LiveSource::start(
        &SourceSpec::Video(video),
        &LiveOptions {
            realtime: true,
            ..LiveOptions::default()
        },
    )
    .unwrap();
    let e = FaceSet::load(&dir, &LiveOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("already running"), "{e}");
    drop(live);
    assert!(FaceSet::load(&dir, &LiveOptions::default()).is_ok());
    // A reading never depends on what ran before: read again, bit for bit the same.
    let a = FaceSet::load(&dir, &LiveOptions::default()).unwrap();
    let b = FaceSet::load(&dir, &LiveOptions::default()).unwrap();
    for class in 0..CLASSES.len() {
        assert_eq!(a.readings(class), b.readings(class));
    }
}
