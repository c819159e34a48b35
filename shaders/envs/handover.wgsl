// Bimanual handover: the same model as envs/src/handover.rs, line by line.
#import common/rng
#import common/math
#import common/arm


struct Events {
    dropped: bool,
    contact: f32,
}

struct Subgoal {
    pos: vec3<f32>,
    yaw: f32,
}

struct Reach {
    goal: vec3<f32>,
    yaw: f32,
    close: bool,
}

fn action_bounds(k: u32) -> vec2<f32> {
    return vec2<f32>(-1.0, 1.0);
}

fn grasp_site(s: State, which: u32) -> vec3<f32> {
    let y = s.half[1] - GRASP_INSET;
    return vec3<f32>(0.0, select(y, -y, which == 0u), 0.0);
}

fn hand_for(bar: vec3<f32>, bar_yaw: f32, grip: vec3<f32>) -> vec3<f32> {
    return bar + rot(bar_yaw, 0.0) * grip;
}

// Closing fingers of arm `which` grasp the bar they reach.
fn try_grasp(s: ptr<function, State>, arm: ptr<function, Arm>, prev: Arm, close: bool, which: u32, bar_rot: mat3x3<f32>) {
    if !close || prev.held == 1u || (*arm).held == 1u {
        return;
    }
    let r = arm_rot(*arm);
    let bar = v3((*s).bar);
    let g = grip(r, v3((*arm).pos), bar, bar_rot, v3((*s).half));
    if g.graspable && prev.width >= g.width && (*arm).width <= g.width {
        (*arm).held = 1u;
        (*arm).width = g.held_width;
        (*arm).pos = a3(v3((*arm).pos) + r[0] * g.local.x);
        let gp = transpose(bar_rot) * (v3((*arm).pos) - bar);
        let rel = nearest_half((*s).bar_yaw - (*arm).yaw, 0.0);
        if which == 0u {
            (*s).grip_a = a3(gp);
            (*s).rel_a = rel;
        } else {
            (*s).grip_b = a3(gp);
            (*s).rel_b = rel;
        }
        if (*s).leader == LEADER_NONE {
            (*s).leader = which + 1u;
        }
    }
}

fn substep(s: ptr<function, State>, cmd_a: Command, cmd_b: Command, h: f32) -> Events {
    var ev = Events(false, 0.0);
    let pa = (*s).a;
    let pb = (*s).b;
    var na = arm_drive(pa, cmd_a, h);
    var nb = arm_drive(pb, cmd_b, h);
    let held_before = (*s).leader != LEADER_NONE;
    if pa.held == 1u && !cmd_a.close {
        na.held = 0u;
    }
    if pb.held == 1u && !cmd_b.close {
        nb.held = 0u;
    }
    if na.held == 0u {
        na.width = arm_fingers(pa, cmd_a.close, 0.0, h);
    }
    if nb.held == 0u {
        nb.width = arm_fingers(pb, cmd_b.close, 0.0, h);
    }
    var leader = LEADER_NONE;
    if (*s).leader == LEADER_A && na.held == 1u {
        leader = LEADER_A;
    } else if (*s).leader == LEADER_B && nb.held == 1u {
        leader = LEADER_B;
    } else if na.held == 1u {
        leader = LEADER_A;
    } else if nb.held == 1u {
        leader = LEADER_B;
    }
    (*s).leader = leader;
    if leader != LEADER_NONE {
        let lead_a = leader == LEADER_A;
        var lead = nb;
        var grip = v3((*s).grip_b);
        var rel = (*s).rel_b;
        var follower = na;
        var fgrip = v3((*s).grip_a);
        var frel = (*s).rel_a;
        var fprev = pa;
        if lead_a {
            lead = na;
            grip = v3((*s).grip_a);
            rel = (*s).rel_a;
            follower = nb;
            fgrip = v3((*s).grip_b);
            frel = (*s).rel_b;
            fprev = pb;
        }
        let yaw = lead.yaw + rel;
        var bar = v3(lead.pos) - rot(yaw, 0.0) * grip;
        let lift = max((*s).half[2] - bar.z, 0.0);
        bar.z = bar.z + lift;
        lead.pos[2] = lead.pos[2] + lift;
        if lift > 0.0 {
            lead.vel[2] = 0.0;
        }
        ev.contact = lift;
        (*s).bar = a3(bar);
        (*s).bar_yaw = yaw;
        (*s).bar_vz = 0.0;
        if follower.held == 1u {
            let off = length(v3(follower.pos) - hand_for(bar, yaw, fgrip));
            let twist = abs(follower.yaw + frel - yaw);
            if off > params.slip_offset || twist > params.slip_yaw {
                follower.held = 0u;
                follower.width = arm_fingers(fprev, true, 0.0, h);
            }
        }
        if lead_a {
            na = lead;
            nb = follower;
        } else {
            nb = lead;
            na = follower;
        }
    } else {
        if held_before && (*s).bar[2] - (*s).half[2] > params.drop_height {
            ev.dropped = true;
        }
        (*s).bar_vz = (*s).bar_vz - GRAVITY * h;
        let z = (*s).bar[2] + (*s).bar_vz * h;
        if z < (*s).half[2] {
            (*s).bar[2] = (*s).half[2];
            (*s).bar_vz = 0.0;
        } else {
            (*s).bar[2] = z;
        }
    }
    let bar_rot = rot((*s).bar_yaw, 0.0);
    try_grasp(s, &na, pa, cmd_a.close, 0u, bar_rot);
    try_grasp(s, &nb, pb, cmd_b.close, 1u, bar_rot);
    if na.held == 1u && nb.held == 1u {
        (*s).handed = 1u;
    }
    (*s).a = na;
    (*s).b = nb;
    return ev;
}

fn stage_of(s: State) -> u32 {
    if s.a.held == 1u && s.b.held == 1u {
        return STAGE_BOTH;
    }
    if s.handed == 1u {
        return STAGE_PLACE;
    }
    if s.a.held == 1u {
        return STAGE_CARRY;
    }
    return STAGE_REACH;
}

fn resting(s: State) -> bool {
    return s.leader == LEADER_NONE && s.bar_vz == 0.0 && s.bar[2] - s.half[2] <= params.rest_height;
}

fn is_success(s: State) -> bool {
    let dx = s.bar[0] - s.zone[0];
    let dy = s.bar[1] - s.zone[1];
    return s.handed == 1u && resting(s) && sqrt(dx * dx + dy * dy) <= s.zone_r;
}

fn bar_goal(s: State, stage: u32) -> Subgoal {
    if stage == STAGE_REACH {
        return Subgoal(v3(s.bar), s.bar_yaw);
    }
    if stage == STAGE_PLACE {
        return Subgoal(vec3<f32>(s.zone[0], s.zone[1], s.half[2]), 0.0);
    }
    return Subgoal(HANDOVER, 0.0);
}

fn site(s: State, goal: Subgoal, which: u32) -> Subgoal {
    var arm = s.b;
    var grip = v3(s.grip_b);
    if which == 0u {
        arm = s.a;
        grip = v3(s.grip_a);
    }
    if arm.held == 0u {
        grip = grasp_site(s, which);
    }
    return Subgoal(hand_for(goal.pos, goal.yaw, grip), nearest_half(goal.yaw, arm.yaw));
}

fn subgoals(s: State, stage: u32) -> array<Subgoal, 2> {
    let goal = bar_goal(s, stage);
    if stage == STAGE_REACH {
        return array<Subgoal, 2>(site(s, goal, 0u), Subgoal(HOME_B, 0.0));
    }
    if stage == STAGE_CARRY {
        let b = site(s, goal, 1u);
        return array<Subgoal, 2>(site(s, goal, 0u), Subgoal(b.pos + vec3<f32>(0.0, 0.0, 0.04), b.yaw));
    }
    return array<Subgoal, 2>(Subgoal(HOME_A, 0.0), site(s, goal, 1u));
}

fn follower_offset(s: State) -> f32 {
    if s.a.held == 1u && s.b.held == 1u {
        var arm = s.a;
        var grip = v3(s.grip_a);
        if s.leader == LEADER_A {
            arm = s.b;
            grip = v3(s.grip_b);
        }
        return length(v3(arm.pos) - hand_for(v3(s.bar), s.bar_yaw, grip));
    }
    return 0.0;
}

fn env_reset(i: u32, episode: u32) -> State {
    var r = rng_new(rt.seed, STREAM_RESET, i, episode);
    var s: State;
    let half_x = rng_uniform(&r, params.half_x_min, params.half_x_max);
    let half_y = rng_uniform(&r, params.half_y_min, params.half_y_max);
    s.half = array<f32, 3>(half_x, half_y, half_x);
    let bx = rng_uniform(&r, -0.1, 0.1);
    let by = rng_uniform(&r, -0.25, -0.15);
    s.bar = array<f32, 3>(bx, by, half_x);
    s.bar_yaw = rng_uniform(&r, -0.3, 0.3);
    let tx = rng_uniform(&r, -0.1, 0.1);
    let ty = rng_uniform(&r, 0.15, 0.25);
    s.zone = array<f32, 2>(tx, ty);
    let ax = rng_uniform(&r, -0.03, 0.03);
    let ay = rng_uniform(&r, -0.03, 0.03);
    let az = rng_uniform(&r, -0.03, 0.03);
    s.a = arm_at(HOME_A + vec3<f32>(ax, ay, az), 0.0, 0.0);
    let cx = rng_uniform(&r, -0.03, 0.03);
    let cy = rng_uniform(&r, -0.03, 0.03);
    let cz = rng_uniform(&r, -0.03, 0.03);
    s.b = arm_at(HOME_B + vec3<f32>(cx, cy, cz), 0.0, 0.0);
    s.bar_vz = 0.0;
    s.grip_a = array<f32, 3>(0.0, 0.0, 0.0);
    s.rel_a = 0.0;
    s.grip_b = array<f32, 3>(0.0, 0.0, 0.0);
    s.rel_b = 0.0;
    s.zone_r = params.zone_r;
    s.leader = LEADER_NONE;
    s.handed = 0u;
    s.max_stage = 0u;
    s.contact = 0.0;
    s._pad = 0u;
    return s;
}

fn arm_dense(arm: Arm, goal: Subgoal) -> f32 {
    return 0.5 * pose_reward(v3(arm.pos), arm_rot(arm), goal.pos, rot(goal.yaw, 0.0), params.sigma_pos, params.sigma_rot);
}

fn env_step(i: u32, s: ptr<function, State>) -> StepResult {
    let cmd_a = command_from_action(vec3<f32>(action(i, 0u), action(i, 1u), action(i, 2u)), 0.0, action(i, 3u), action(i, 4u));
    let cmd_b = command_from_action(vec3<f32>(action(i, 5u), action(i, 6u), action(i, 7u)), 0.0, action(i, 8u), action(i, 9u));
    let h = params.dt / f32(SUBSTEPS);
    var dropped = false;
    var contact = 0.0;
    for (var k = 0u; k < SUBSTEPS; k = k + 1u) {
        let ev = substep(s, cmd_a, cmd_b, h);
        dropped = dropped || ev.dropped;
        contact = contact + ev.contact;
    }
    (*s).contact = contact;
    let stage = stage_of(*s);
    let new_stages = select(0u, stage - (*s).max_stage, stage > (*s).max_stage);
    (*s).max_stage = max((*s).max_stage, stage);
    let success = is_success(*s);
    let goals = subgoals(*s, stage);
    let dense = arm_dense((*s).a, goals[0]) + arm_dense((*s).b, goals[1]);
    let reward = params.w_stage * f32(new_stages) + select(0.0, params.w_success, success) + params.w_dense * dense
        - select(0.0, params.w_drop, dropped);
    return StepResult(reward, success || dropped, false, success);
}

fn observe_arm(b: u32, a: Arm) {
    let ao = arm_observation(a);
    for (var k = 0u; k < 9u; k = k + 1u) {
        obs[b + k] = ao[k];
    }
}

fn env_observe(i: u32, s: State) {
    let b = i * OBS_DIM;
    observe_arm(b, s.a);
    observe_arm(b + 9u, s.b);
    obs[b + 18u] = s.bar[0];
    obs[b + 19u] = s.bar[1];
    obs[b + 20u] = s.bar[2];
    obs[b + 21u] = s.bar_yaw;
    obs[b + 22u] = s.zone[0];
    obs[b + 23u] = s.zone[1];
    let site_a = hand_for(v3(s.bar), s.bar_yaw, grasp_site(s, 0u)) - v3(s.a.pos);
    let site_b = hand_for(v3(s.bar), s.bar_yaw, grasp_site(s, 1u)) - v3(s.b.pos);
    obs[b + 24u] = site_a.x;
    obs[b + 25u] = site_a.y;
    obs[b + 26u] = site_a.z;
    obs[b + 27u] = site_b.x;
    obs[b + 28u] = site_b.y;
    obs[b + 29u] = site_b.z;
    obs[b + 30u] = s.zone[0] - s.bar[0];
    obs[b + 31u] = s.zone[1] - s.bar[1];
    obs[b + 32u] = s.half[0];
    obs[b + 33u] = s.half[1];
    obs[b + 34u] = s.half[2];
    let stage = stage_of(s);
    let goals = subgoals(s, stage);
    let p = i * PRIV_DIM;
    priv_obs[p] = f32(s.leader);
    priv_obs[p + 1u] = f32(s.handed);
    priv_obs[p + 2u] = follower_offset(s);
    priv_obs[p + 3u] = s.half[0];
    priv_obs[p + 4u] = s.half[1];
    priv_obs[p + 5u] = s.half[2];
    priv_obs[p + 6u] = f32(stage);
    priv_obs[p + 7u] = goals[0].pos.x;
    priv_obs[p + 8u] = goals[0].pos.y;
    priv_obs[p + 9u] = goals[0].pos.z;
    priv_obs[p + 10u] = goals[0].yaw;
    priv_obs[p + 11u] = goals[1].pos.x;
    priv_obs[p + 12u] = goals[1].pos.y;
    priv_obs[p + 13u] = goals[1].pos.z;
    priv_obs[p + 14u] = goals[1].yaw;
    priv_obs[p + 15u] = f32(s.max_stage);
}

// Handover::reach.
fn reach(s: State, which: u32) -> Reach {
    var arm = s.b;
    if which == 0u {
        arm = s.a;
    }
    let st = hand_for(v3(s.bar), s.bar_yaw, grasp_site(s, which));
    let yaw = nearest_half(s.bar_yaw, arm.yaw);
    let g = approach(arm, st, yaw, 2.0 * s.half[0]);
    return Reach(g.goal, yaw, g.close);
}

fn drive_to(out: ptr<function, array<f32, ACT_DIM>>, k0: u32, arm: Arm, g: Reach, noise: f32, r: ptr<function, Rng>) {
    let c = steer(arm, g.goal, g.yaw, 0.0, g.close);
    for (var k = 0u; k < 3u; k = k + 1u) {
        (*out)[k0 + k] = c.t[k] + noise * rng_normal(r);
    }
    (*out)[k0 + 3u] = c.yaw + noise * rng_normal(r);
    (*out)[k0 + 4u] = c.grip + noise * rng_normal(r);
}

// The expert of Handover::expert.
fn env_expert(s: State, noise: f32, r: ptr<function, Rng>) -> array<f32, ACT_DIM> {
    let stage = stage_of(s);
    var ga: Reach;
    var gb: Reach;
    if stage == STAGE_REACH {
        ga = reach(s, 0u);
        gb = Reach(HOME_B, 0.0, false);
    } else if stage == STAGE_CARRY {
        let goals = subgoals(s, STAGE_CARRY);
        let d = v3(s.bar) - HANDOVER;
        let miss = max(length(d) / 0.01, abs(s.bar_yaw) / 0.05);
        let wait = held_back(miss);
        ga = Reach(goals[0].pos, goals[0].yaw, true);
        let rb = reach(s, 1u);
        gb = Reach(rb.goal + (goals[1].pos - rb.goal) * wait, rb.yaw + wait * (goals[1].yaw - rb.yaw), rb.close && miss < 1.0);
    } else if stage == STAGE_BOTH {
        ga = Reach(v3(s.a.pos) + vec3<f32>(0.0, 0.0, 0.01), s.a.yaw, false);
        gb = Reach(v3(s.b.pos), s.b.yaw, true);
    } else {
        if s.b.held == 1u {
            let bar = bar_goal(s, STAGE_PLACE).pos;
            let dx = s.bar[0] - bar.x;
            let dy = s.bar[1] - bar.y;
            let off = sqrt(dx * dx + dy * dy);
            let lift = 0.06 * clip((off - 0.02) / 0.02, 0.0, 1.0) - 0.005;
            let hand = hand_for(vec3<f32>(bar.x, bar.y, bar.z + lift), 0.0, v3(s.grip_b));
            let down = off < 0.02 && s.bar[2] - s.half[2] < 0.005;
            gb = Reach(hand, nearest_half(0.0 - s.rel_b, s.b.yaw), !down);
        } else {
            gb = reach(s, 1u);
        }
        ga = Reach(HOME_A, 0.0, false);
    }
    var out: array<f32, ACT_DIM>;
    drive_to(&out, 0u, s.a, ga, noise, r);
    drive_to(&out, 5u, s.b, gb, noise, r);
    return out;
}
