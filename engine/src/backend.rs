//! Backend selection and the one wgpu device of the process.
//!
//! `--backend cpu|gpu|auto` (or `WGRL_BACKEND`) chooses; `WGRL_ADAPTER=<substring>` picks an
//! adapter by name. `auto` takes a hardware GPU when there is one and the CPU backend otherwise;
//! a software adapter (lavapipe/llvmpipe) is used when named or by `gpu` with nothing else.

use crate::Error;
use std::sync::OnceLock;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendKind {
    Cpu,
    Gpu,
    Auto,
}

impl std::str::FromStr for BackendKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" => Ok(Self::Cpu),
            "gpu" => Ok(Self::Gpu),
            "auto" => Ok(Self::Auto),
            _ => Err(Error::UnknownBackend(s.to_string())),
        }
    }
}

impl BackendKind {
    /// The explicit choice if given, else `WGRL_BACKEND`, else `auto`.
    pub fn resolve(explicit: Option<BackendKind>) -> Result<Self, Error> {
        match explicit {
            Some(k) => Ok(k),
            None => match std::env::var("WGRL_BACKEND") {
                Ok(v) if !v.trim().is_empty() => v.parse(),
                _ => Ok(Self::Auto),
            },
        }
    }
}

/// Where a batch of envs runs.
#[derive(Clone, Copy)]
pub enum Backend {
    /// Native Rust over structure-of-arrays state, split across the engine's worker threads
    /// (`WGRL_THREADS`, default one per core).
    Cpu,
    Gpu(&'static GpuContext),
}

impl Backend {
    /// Resolves a choice to a backend (see the module docs).
    pub fn select(kind: BackendKind) -> Result<Self, Error> {
        match kind {
            BackendKind::Cpu => Ok(Backend::Cpu),
            BackendKind::Gpu => GpuContext::get().map(Backend::Gpu),
            BackendKind::Auto => match GpuContext::get() {
                Ok(ctx) if !ctx.is_software() || adapter_filter().is_some() => Ok(Backend::Gpu(ctx)),
                _ => Ok(Backend::Cpu),
            },
        }
    }

    /// `cpu`, or `gpu`.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Gpu(_) => "gpu",
        }
    }

    /// The adapter's name, or a description of the CPU backend.
    pub fn adapter_name(&self) -> String {
        match self {
            Backend::Cpu => format!("native ({} threads)", crate::pool::Pool::global().threads()),
            Backend::Gpu(ctx) => ctx.info.name.clone(),
        }
    }
}

fn adapter_filter() -> Option<String> {
    std::env::var("WGRL_ADAPTER").ok().filter(|s| !s.trim().is_empty())
}

/// The process-wide wgpu instance, adapter, device and queue, shared by simulation and learners.
pub struct GpuContext {
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
}

fn instance() -> &'static wgpu::Instance {
    // One Instance per process: the Vulkan loader crashes when instances come and go on several
    // threads at once (as cubecl notes), and tests run on several threads.
    static INSTANCE: OnceLock<wgpu::Instance> = OnceLock::new();
    INSTANCE.get_or_init(|| {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        if std::env::var("WGPU_BACKEND").is_err() {
            desc.backends = wgpu::Backends::PRIMARY;
        }
        wgpu::Instance::new(desc)
    })
}

/// Every adapter wgpu finds, in its order.
pub fn adapters() -> Vec<wgpu::Adapter> {
    pollster::block_on(instance().enumerate_adapters(wgpu::Backends::all()))
}

fn is_software(info: &wgpu::AdapterInfo) -> bool {
    info.device_type == wgpu::DeviceType::Cpu
}

impl GpuContext {
    /// The process's device, created on first use from the adapter the rules above pick.
    pub fn get() -> Result<&'static GpuContext, Error> {
        static CTX: OnceLock<Result<GpuContext, String>> = OnceLock::new();
        CTX.get_or_init(|| Self::create().map_err(|e| e.to_string())).as_ref().map_err(|e| Error::NoAdapter(e.clone()))
    }

    pub fn is_software(&self) -> bool {
        is_software(&self.info)
    }

    fn create() -> Result<GpuContext, Error> {
        let all = adapters();
        let adapter = match adapter_filter() {
            Some(want) => {
                let w = want.to_ascii_lowercase();
                let names: Vec<String> = all.iter().map(|a| a.get_info().name).collect();
                all.into_iter()
                    .find(|a| a.get_info().name.to_ascii_lowercase().contains(&w))
                    .ok_or_else(|| Error::NoAdapter(format!("WGRL_ADAPTER='{want}' matches none of {names:?}")))?
            }
            None => {
                // Hardware first; a software adapter only when nothing else exists.
                let mut all = all;
                all.sort_by_key(|a| is_software(&a.get_info()));
                all.into_iter().next().ok_or_else(|| {
                    Error::NoAdapter(
                        "wgpu found no adapter (install a Vulkan driver; for a software one: \
                         apt-get install mesa-vulkan-drivers libvulkan1)"
                            .into(),
                    )
                })?
            }
        };
        let info = adapter.get_info();
        // Take what the adapter offers: large batches need big storage bindings, and burn's
        // kernels on this same device use optional features (64-bit integers among them). As
        // cubecl does, leave out mappable primary buffers (slow on discrete GPUs).
        let limits = adapter.limits();
        let features = adapter.features().difference(wgpu::Features::MAPPABLE_PRIMARY_BUFFERS);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("wgrl"),
            required_features: features,
            required_limits: limits,
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::NoAdapter(format!("{}: request_device failed: {e}", info.name)))?;
        Ok(GpuContext { instance: instance().clone(), adapter, device, queue, info })
    }
}
