//! The simulated operator: its spec's errors, that without corruption it is the expert (stepping
//! with its commands retraces `step_policy(Expert)`), that it moves at most `axes` axes, and that
//! its delay hands over exactly the intents of `delay` steps before.

use wgrl_data::{Operator, OperatorSpec};
use wgrl_engine::{Backend, Policy};

fn spec(text: &str) -> OperatorSpec {
    text.parse().unwrap_or_else(|e| panic!("{text}: {e}"))
}

#[test]
fn bad_specs_name_what_is_wrong() {
    let err = |t: &str| t.parse::<OperatorSpec>().unwrap_err().to_string();
    assert!(err("random").contains("'random' is not a simulated operator"), "{}", err("random"));
    assert!(err("expert:noise=-1").contains("noise"));
    assert!(err("expert:axes=two").contains("axes"));
    assert!(err("expert:speed=2").contains("unknown key speed"));
    assert!(err("expert:delay=1,delay=2").contains("delay is given twice"));
    assert!(err("expert:noise").contains("key=value"));
    assert_eq!(spec("expert"), OperatorSpec { noise: 0.0, axes: 0, delay: 0 });
    assert_eq!(spec("expert:noise=0.5,axes=2,delay=3"), OperatorSpec { noise: 0.5, axes: 2, delay: 3 });
}

#[test]
fn an_uncorrupted_operator_is_the_expert() {
    for env in ["insert-side", "drawer", "nav"] {
        let mut a = wgrl_envs::make(env, 6, 4, Backend::Cpu).unwrap();
        let mut b = wgrl_envs::make(env, 6, 4, Backend::Cpu).unwrap();
        let mut op = Operator::new(spec("expert"));
        for _ in 0..120 {
            let command = op.act(a.as_mut()).unwrap();
            a.step(&command).unwrap();
            b.step_policy(Policy::Expert { noise: 0.0 }, 1).unwrap();
            assert_eq!(a.outputs().unwrap().obs, b.outputs().unwrap().obs, "{env}");
        }
    }
}

#[test]
fn the_operator_moves_at_most_its_axes_and_hands_over_delayed_intents() {
    let mut env = wgrl_envs::make("insert-side", 16, 2, Backend::Cpu).unwrap();
    let ad = env.spec().action_dim();
    let mut one_axis = Operator::new(spec("expert:noise=0.3,axes=1"));
    let mut every_axis = Operator::new(spec("expert:noise=0.3"));
    let mut delayed = Operator::new(spec("expert:noise=0.3,delay=2"));
    let mut intents = Vec::new();
    for t in 0..40 {
        let few = one_axis.act(env.as_mut()).unwrap();
        for row in few.chunks_exact(ad) {
            assert!(row.iter().filter(|x| **x != 0.0).count() <= 1, "step {t}: {row:?}");
        }
        let all = every_axis.act(env.as_mut()).unwrap();
        assert!(
            all.chunks_exact(ad).all(|row| row.iter().filter(|x| **x != 0.0).count() > 1),
            "noise moves every axis"
        );
        // The one-axis command keeps the noisy expert's value on the axis it moves.
        for (f, a) in few.iter().zip(&all) {
            assert!(*f == 0.0 || f == a);
        }
        let late = delayed.act(env.as_mut()).unwrap();
        intents.push(all);
        assert_eq!(late, intents[t.max(2) - 2], "step {t}");
        env.step(&vec![0.1; env.num_envs() * ad]).unwrap();
    }
}
