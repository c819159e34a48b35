//! The CPU backend's per-step hot path allocates nothing, for every registered env: counted with
//! a global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use wgrl_engine::{Autoreset, Backend, BatchEnv, Env, Policy, VecEnv};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_per_step<E: Env>(env: E, mode: Autoreset) -> usize {
    // 16 blocks of envs. Larger batches kept the test past libtest's 60 s, whose "has been
    // running" line allocates on the harness's thread and would be counted.
    let n = 1024;
    let mut v = VecEnv::new(env, n, 1, Backend::Cpu).unwrap();
    v.set_autoreset(mode);
    let actions = vec![0.1f32; n * v.spec().action_dim()];
    // Warm up the thread pool, then count over steps that include autoresets.
    v.step_policy(Policy::Random, 5).unwrap();
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    for _ in 0..200 {
        v.step(&actions).unwrap();
        v.step_policy(Policy::Random, 1).unwrap();
        v.step_policy(Policy::Expert { noise: 0.3 }, 1).unwrap();
    }
    ALLOCATIONS.load(Ordering::SeqCst) - before
}

struct Count;

impl wgrl_envs::EnvVisitor for Count {
    type Output = usize;
    fn visit<E: Env + Clone>(self, env: E) -> usize {
        // Next-step autoreset holds envs for a step: that path too.
        allocations_per_step(env.clone(), Autoreset::SameStep) + allocations_per_step(env, Autoreset::NextStep)
    }
}

#[test]
fn cpu_steps_of_every_env_do_not_allocate() {
    // One test function: the counter is global, so nothing else may run beside it.
    for name in wgrl_envs::NAMES {
        assert_eq!(wgrl_envs::visit(name, Count).unwrap(), 0, "{name}");
    }
}
