//! Backend selection and the one wgpu device of the process.
//!
//! `--backend cpu|gpu|auto` (or `WGRL_BACKEND`) chooses; `WGRL_ADAPTER=<substring>` picks an
//! adapter by name. `auto` takes a hardware GPU when there is one and the CPU backend otherwise;
//! a software adapter (lavapipe/llvmpipe) is used when named or by `gpu` with nothing else.
//! Under a scheduler that hands out GPUs by `CUDA_VISIBLE_DEVICES` (which Vulkan ignores), the
//! adapter is the one on that GPU's PCI bus ([`scheduled_adapter`]), or an error.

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

/// Which of `adapters` (name, PCI bus id as wgpu reports it, software?) is the GPU the scheduler
/// gave this process: the first entry of `visible` (`CUDA_VISIBLE_DEVICES`: an index, which
/// Slurm and nvidia-smi number in PCI bus order, or a `GPU-...` UUID), found in `gpus`
/// (nvidia-smi's `index, uuid, pci.bus_id` rows, `None` without nvidia-smi) and matched to an
/// adapter by bus id. Where the bus ids say nothing, a lone hardware adapter for a lone visible
/// GPU is taken (the scheduler hid the others). Otherwise an error, rather than every trial on
/// the same GPU.
pub fn scheduled_adapter(
    visible: &str,
    gpus: Option<&str>,
    adapters: &[(String, String, bool)],
) -> Result<usize, String> {
    let entries: Vec<&str> = visible.split(',').map(str::trim).filter(|e| !e.is_empty()).collect();
    let first = match entries.first() {
        Some(&e) if e != "-1" && e != "NoDevFiles" => e,
        _ => return Err(format!("CUDA_VISIBLE_DEVICES='{visible}' gives this process no GPU")),
    };
    let hardware: Vec<usize> = (0..adapters.len()).filter(|&i| !adapters[i].2).collect();
    let bus = |text: &str| -> Option<Vec<u32>> {
        let parts: Option<Vec<u32>> =
            text.trim().split([':', '.']).map(|p| u32::from_str_radix(p.trim(), 16).ok()).collect();
        parts.filter(|p| p.len() == 4)
    };
    let wanted = gpus.and_then(|table| {
        table.lines().find_map(|row| {
            let cols: Vec<&str> = row.split(',').map(str::trim).collect();
            (cols.len() == 3 && (cols[0] == first || cols[1] == first)).then(|| bus(cols[2])).flatten()
        })
    });
    if let Some(want) = &wanted {
        if let Some(&i) = hardware.iter().find(|&&i| bus(&adapters[i].1).as_ref() == Some(want)) {
            return Ok(i);
        }
    }
    if entries.len() == 1 && hardware.len() == 1 && adapters[hardware[0]].1.trim().is_empty() {
        return Ok(hardware[0]);
    }
    let names: Vec<String> = hardware.iter().map(|&i| format!("{} (bus {:?})", adapters[i].0, adapters[i].1)).collect();
    Err(format!(
        "CUDA_VISIBLE_DEVICES='{visible}': cannot tell which adapter is GPU {first} ({}; adapters: {}); \
         set WGRL_ADAPTER to its name",
        match &wanted {
            Some(b) => format!("nvidia-smi puts it on bus {b:x?}, which no adapter reports"),
            None if gpus.is_none() => "no nvidia-smi to ask".to_string(),
            None => "nvidia-smi does not list it".to_string(),
        },
        if names.is_empty() { "none in hardware".to_string() } else { names.join(", ") }
    ))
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
            None if std::env::var("CUDA_VISIBLE_DEVICES").is_ok_and(|v| !v.trim().is_empty()) => {
                let visible = std::env::var("CUDA_VISIBLE_DEVICES").unwrap_or_default();
                let gpus = std::process::Command::new("nvidia-smi")
                    .args(["--query-gpu=index,uuid,pci.bus_id", "--format=csv,noheader"])
                    .output()
                    .ok()
                    .filter(|o| o.status.success())
                    .map(|o| String::from_utf8_lossy(&o.stdout).to_string());
                let found: Vec<(String, String, bool)> = all
                    .iter()
                    .map(|a| a.get_info())
                    .map(|i| (i.name.clone(), i.device_pci_bus_id.clone(), is_software(&i)))
                    .collect();
                let k = scheduled_adapter(&visible, gpus.as_deref(), &found).map_err(Error::NoAdapter)?;
                all.into_iter().nth(k).expect("an index into the adapters")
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
        device.set_device_lost_callback(|reason, message| {
            let _ = DEVICE_LOST.set(format!("{reason:?}: {message}"));
        });
        Ok(GpuContext { instance: instance().clone(), adapter, device, queue, info })
    }

    /// Why the device was lost (a driver reset, a removed GPU, [`GpuContext::inject_loss`]),
    /// once it has been: every later readback or sync fails with [`Error::DeviceLost`].
    pub fn lost(&self) -> Option<&'static str> {
        DEVICE_LOST.get().map(String::as_str)
    }

    /// `Err(DeviceLost)` once the device is lost.
    pub fn check(&self) -> Result<(), Error> {
        match self.lost() {
            Some(why) => Err(Error::DeviceLost(format!("{}: {why}", self.info.name))),
            None => Ok(()),
        }
    }

    /// Loses the device for real, as a driver reset would (wgpu's `Device::destroy`): how the
    /// tests provoke device loss, which no software adapter does by itself. `WGRL_INJECT_DEVICE_LOSS
    /// = N` calls it from the N-th batched env step on the device.
    pub fn inject_loss(&self) {
        let _ = DEVICE_LOST.set("destroyed (WGRL_INJECT_DEVICE_LOSS)".into());
        self.device.destroy();
    }
}

/// Set by the device's lost callback (one device per process).
static DEVICE_LOST: OnceLock<String> = OnceLock::new();

/// `WGRL_INJECT_DEVICE_LOSS`: the batched env step on the device that loses it (see
/// [`GpuContext::inject_loss`]); `None` when unset.
pub(crate) fn injected_loss_step() -> Option<u64> {
    static AT: OnceLock<Option<u64>> = OnceLock::new();
    *AT.get_or_init(|| std::env::var("WGRL_INJECT_DEVICE_LOSS").ok().and_then(|v| v.trim().parse().ok()))
}

#[cfg(test)]
mod tests {
    use super::scheduled_adapter;

    fn adapters(buses: &[&str]) -> Vec<(String, String, bool)> {
        let mut v: Vec<(String, String, bool)> =
            buses.iter().enumerate().map(|(i, b)| (format!("NVIDIA H100 #{i}"), b.to_string(), false)).collect();
        v.push(("llvmpipe".into(), String::new(), true));
        v
    }

    const SMI: &str = "0, GPU-aaaa, 00000000:18:00.0\n1, GPU-bbbb, 00000000:2A:00.0\n2, GPU-cccc, 00000000:3B:00.0\n";

    #[test]
    fn the_visible_gpu_is_found_by_its_bus_by_index_or_uuid() {
        // wgpu lists them in its own order, with a 4-digit domain.
        let a = adapters(&["0000:3b:00.0", "0000:18:00.0", "0000:2a:00.0"]);
        assert_eq!(scheduled_adapter("1", Some(SMI), &a), Ok(2));
        assert_eq!(scheduled_adapter("2,0", Some(SMI), &a), Ok(0), "the first entry");
        assert_eq!(scheduled_adapter("GPU-aaaa", Some(SMI), &a), Ok(1));
    }

    #[test]
    fn what_cannot_be_told_apart_is_an_error_not_a_guess() {
        let a = adapters(&["", ""]);
        let e = scheduled_adapter("1", Some(SMI), &a).unwrap_err();
        assert!(e.contains("cannot tell which adapter is GPU 1") && e.contains("WGRL_ADAPTER"), "{e}");
        let e = scheduled_adapter("1", None, &a).unwrap_err();
        assert!(e.contains("no nvidia-smi"), "{e}");
        assert!(scheduled_adapter("7", Some(SMI), &adapters(&["0000:18:00.0"])).unwrap_err().contains("does not list"));
        assert!(scheduled_adapter("-1", Some(SMI), &a).unwrap_err().contains("no GPU"));
        assert!(scheduled_adapter("", Some(SMI), &a).unwrap_err().contains("no GPU"));
        // The scheduler hid the other GPUs: one visible, one hardware adapter.
        assert_eq!(scheduled_adapter("0", None, &adapters(&[""])), Ok(0));
    }
}
