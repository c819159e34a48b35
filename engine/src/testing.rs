//! Helpers for tests that need a GPU adapter: they run on whatever adapter exists (lavapipe on
//! CI), print one skip line without one, and fail instead under `WGRL_REQUIRE_GPU=1`.

use crate::backend::GpuContext;

/// The process's GPU context, or `None` (with a skip line) when there is no adapter.
/// Panics when `WGRL_REQUIRE_GPU=1` and there is no adapter.
pub fn gpu_or_skip(test: &str) -> Option<&'static GpuContext> {
    match GpuContext::get() {
        Ok(ctx) => Some(ctx),
        Err(e) => {
            if std::env::var("WGRL_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("{test}: WGRL_REQUIRE_GPU=1 but {e}");
            }
            eprintln!("SKIP {test}: {e}");
            None
        }
    }
}
