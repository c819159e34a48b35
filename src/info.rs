//! `wgrl info [--json]`: backends and adapters found, with the limits that matter for batches.

use anyhow::Result;
use serde_json::json;
use wgrl_engine::backend::adapters;
use wgrl_engine::{Backend, BackendKind};

#[derive(clap::Args)]
pub struct Args {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let cpu = json!({
        "backend": "cpu",
        "threads": rayon_threads(),
        "simd": simd_features(),
    });
    let gpus: Vec<serde_json::Value> = adapters()
        .iter()
        .map(|a| {
            let i = a.get_info();
            let l = a.limits();
            json!({
                "name": i.name,
                "api": format!("{:?}", i.backend),
                "type": format!("{:?}", i.device_type),
                "driver": i.driver,
                "driver_info": i.driver_info,
                "max_storage_buffer_binding_size": l.max_storage_buffer_binding_size,
                "max_buffer_size": l.max_buffer_size,
                "max_storage_buffers_per_shader_stage": l.max_storage_buffers_per_shader_stage,
                "max_compute_workgroups_per_dimension": l.max_compute_workgroups_per_dimension,
                "max_compute_invocations_per_workgroup": l.max_compute_invocations_per_workgroup,
            })
        })
        .collect();
    let auto = match Backend::select(BackendKind::resolve(None)?) {
        Ok(b) => format!("{} ({})", b.name(), b.adapter_name()),
        Err(e) => format!("none: {e}"),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&json!({ "cpu": cpu, "adapters": gpus, "auto": auto }))?);
        return Ok(());
    }
    println!("cpu backend: {} threads, SIMD {}", rayon_threads(), simd_features().join(" "));
    if gpus.is_empty() {
        println!("gpu adapters: none found (for a software one: apt-get install mesa-vulkan-drivers libvulkan1)");
    }
    for g in &gpus {
        println!(
            "gpu adapter: {} [{} {}] driver {} {} | storage binding {} MiB, buffer {} MiB, {} storage buffers/stage, {} workgroups/dim",
            g["name"].as_str().unwrap_or(""),
            g["api"].as_str().unwrap_or(""),
            g["type"].as_str().unwrap_or(""),
            g["driver"].as_str().unwrap_or(""),
            g["driver_info"].as_str().unwrap_or(""),
            g["max_storage_buffer_binding_size"].as_u64().unwrap_or(0) >> 20,
            g["max_buffer_size"].as_u64().unwrap_or(0) >> 20,
            g["max_storage_buffers_per_shader_stage"],
            g["max_compute_workgroups_per_dimension"],
        );
    }
    println!("selected by --backend auto (WGRL_BACKEND, WGRL_ADAPTER): {auto}");
    Ok(())
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

fn simd_features() -> Vec<&'static str> {
    let mut v = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        for (name, on) in [
            ("sse4.1", is_x86_feature_detected!("sse4.1")),
            ("avx2", is_x86_feature_detected!("avx2")),
            ("fma", is_x86_feature_detected!("fma")),
            ("avx512f", is_x86_feature_detected!("avx512f")),
        ] {
            if on {
                v.push(name);
            }
        }
    }
    v
}
