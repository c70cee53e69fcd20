//! Criterion benchmarks of the per-step hot path (issue 2): one world step (dynamics +
//! percept), one agent step (select + learn), and one whole in-process step (world +
//! agent + oracle), all with the calibrated default config.

use affect_proc::{AffectSource, Oracle};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::messages::{PoseMsg, View};
use affectrl_shared::Action;
use agent_proc::{new_learner, Experience, Judgement};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use world_proc::World;

fn world_step(c: &mut Criterion) {
    let config = Config::default();
    let mut world = World::new(&config.world).expect("default world");
    let actions = [
        Action::Forward,
        Action::Left,
        Action::Forward,
        Action::RightForward,
    ];
    let mut i = 0;
    c.bench_function("world step (dynamics + percept)", |b| {
        b.iter(|| {
            i = (i + 1) % actions.len();
            let out = world.step(black_box(actions[i]));
            if out.ends_trial() {
                world.reset();
            }
            black_box(out.percept)
        })
    });
}

fn agent_step(c: &mut Criterion) {
    let config = Config::default();
    let mut world = World::new(&config.world).expect("default world");
    let mut learner = new_learner(&config, Setting::None, 1, 0);
    learner.begin_trial(1);
    // A fixed pair of real percepts, so the benchmark measures the learner alone.
    let s = world.reset();
    let s2 = world.step(Action::Forward).percept;
    c.bench_function("agent step (select + learn)", |b| {
        b.iter(|| {
            let a = learner.select(black_box(&s));
            black_box(learner.learn(&Experience {
                s: &s,
                action: a,
                env_reward: 0.0,
                s_next: &s2,
                food: false,
                judgement: Judgement::NotJudged,
            }))
        })
    });
}

fn full_step(c: &mut Criterion) {
    let config = Config::default();
    let mut world = World::new(&config.world).expect("default world");
    let mut learner = new_learner(&config, Setting::C, 1, 0);
    let mut oracle = Oracle::with_rule(
        config.map().expect("default map"),
        config.world.cell_size,
        config.affect.oracle_rule,
    );
    learner.begin_trial(30);
    let mut s = world.reset();
    c.bench_function("in-process step (world + agent + oracle)", |b| {
        b.iter(|| {
            let action = learner.select(&s);
            let out = world.step(action);
            let view = View {
                before: PoseMsg::from(out.before),
                after: PoseMsg::from(out.after),
                ..Default::default()
            };
            let judgement = oracle
                .observe(&view)
                .map_or(Judgement::NotJudged, |a| Judgement::Expressed(a.dominant()));
            learner.learn(&Experience {
                s: &s,
                action,
                env_reward: out.reward,
                s_next: &out.percept,
                food: out.food,
                judgement,
            });
            s = if out.ends_trial() {
                world.reset()
            } else {
                out.percept
            };
        })
    });
}

criterion_group!(benches, world_step, agent_step, full_step);
criterion_main!(benches);
