use wgrl_engine::{Backend, BatchEnv, Policy, VecEnv};
use wgrl_envs::quadruped::{Params, Quadruped, quat_rot};

fn fixed(env: Quadruped, cmd: [f32; 3], noise: f32) {
    let n = 32;
    let mut v = VecEnv::new(env.clone(), n, 1, Backend::Cpu).unwrap();
    let mut st = v.get_state().unwrap();
    for s in st.iter_mut() { s.command = cmd; }
    v.set_state(&st).unwrap();
    let mut falls = 0; let mut acc = [0.0f64; 6]; let mut cnt = 0.0;
    for t in 0..300 {
        v.step_policy(Policy::Expert { noise }, 1).unwrap();
        let o = v.outputs().unwrap().clone();
        let st = v.get_state().unwrap();
        for i in 0..n {
            if o.terminated(i) { falls += 1; }
            let s = &st[i];
            let r = quat_rot(&s.quat);
            let vb = [r[0][0]*s.vel[0]+r[1][0]*s.vel[1]+r[2][0]*s.vel[2], r[0][1]*s.vel[0]+r[1][1]*s.vel[1]+r[2][1]*s.vel[2]];
            if t >= 100 { acc[0] += vb[0] as f64; acc[1] += vb[1] as f64; acc[2] += s.omega[2] as f64; acc[3] += s.pos[2] as f64; acc[4] += -r[2][0] as f64; acc[5] += -r[2][1] as f64; cnt += 1.0; }
        }
    }
    println!("cmd {cmd:?}: falls {falls} v {:.3} {:.3} wz {:.3} h {:.3} g {:.3} {:.3}", acc[0]/cnt, acc[1]/cnt, acc[2]/cnt, acc[3]/cnt, acc[4]/cnt, acc[5]/cnt);
}

#[test]
fn tune() {
    let still = Params { push_interval: 0.0, obs_noise: 0.0, command_interval: 0.0, ..Params::default() };
    for cmd in [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 0.0], [-0.5, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, 1.0], [0.5, 0.0, 0.5]] {
        fixed(Quadruped { params: still }, cmd, 0.0);
    }
}

fn episodes(name: &str, env: Quadruped, noise: f32, n: usize, steps: u32) {
    let mut v = VecEnv::new(env.clone(), n, 3, Backend::Cpu).unwrap();
    let (mut falls, mut ends, mut succ, mut ret) = (0, 0, 0, 0.0f64);
    let (mut err, mut cnt) = (0.0f64, 0.0f64);
    for _ in 0..steps {
        v.step_policy(Policy::Expert { noise }, 1).unwrap();
        let o = v.outputs().unwrap().clone();
        let st = v.get_state().unwrap();
        for i in 0..n {
            if o.terminated(i) && !o.success(i) { falls += 1; }
            if o.success(i) { succ += 1; }
            if o.done(i) { ends += 1; ret += o.episodes[i].final_return as f64; }
            let s = &st[i];
            let r = quat_rot(&s.quat);
            let vb = [r[0][0]*s.vel[0]+r[1][0]*s.vel[1]+r[2][0]*s.vel[2], r[0][1]*s.vel[0]+r[1][1]*s.vel[1]+r[2][1]*s.vel[2]];
            err += (((vb[0]-s.command[0]).powi(2) + (vb[1]-s.command[1]).powi(2)) as f64).sqrt(); cnt += 1.0;
        }
    }
    println!("{name} noise {noise}: episodes {ends} falls {falls} successes {succ} mean return {:.3} mean |v - cmd| {:.3}", ret / ends.max(1) as f64, err / cnt);
}

#[test]
fn whole() {
    episodes("nopush", Quadruped { params: Params { push_interval: 0.0, ..Params::default() } }, 0.0, 64, 2000);

    episodes("nopush-vx", Quadruped { params: Params { push_interval: 0.0, command_vy: 0.0, command_wz: 0.0, ..Params::default() } }, 0.0, 64, 2000);



    for noise in [0.0, 0.1, 0.2, 0.3] {
        episodes("default", Quadruped::default(), noise, 64, 2000);
    }
    for noise in [0.0, 0.3] {
        episodes("nav", Quadruped::nav(), noise, 64, 1000);
    }
}

#[test]
fn diag() {
    let env = Quadruped { params: Params { push_interval: 0.0, command_vy: 0.0, command_wz: 0.0, ..Params::default() } };
    let n = 64;
    let mut v = VecEnv::new(env.clone(), n, 3, Backend::Cpu).unwrap();
    let mut hist: Vec<Vec<String>> = vec![Vec::new(); n];
    for _ in 0..2000 {
        let before = v.get_state().unwrap();
        v.step_policy(Policy::Expert { noise: 0.0 }, 1).unwrap();
        let o = v.outputs().unwrap().clone();
        for i in 0..n {
            let s = &before[i];
            let r = quat_rot(&s.quat);
            let vb = r[0][0]*s.vel[0]+r[1][0]*s.vel[1]+r[2][0]*s.vel[2];
            hist[i].push(format!("t {} cmd {:.2} v {:.2} h {:.3} gx {:.3} gy {:.3} wy {:.2} contact {:04b} q {:?}", s.step, s.command[0], vb, s.pos[2], -r[2][0], -r[2][1], s.omega[1], s.contact, &s.q[..3].iter().map(|x| (x*100.0).round()/100.0).collect::<Vec<_>>()));
            if o.terminated(i) {
                for l in &hist[i][hist[i].len().saturating_sub(70)..] { println!("{l}"); }
                panic!("env {i} fell");
            }
        }
    }
}
