//! The `trident` binary: a thin shell over [`trident::cli`].

use std::process::ExitCode;

fn main() -> ExitCode {
    quiet_vulkan_device_select();
    trident::cli::main()
}

/// Without a desktop session (no `XDG_RUNTIME_DIR`: a service, SSH, CI), Mesa's implicit
/// device-select Vulkan layer still probes for a Wayland display, and the Wayland client library
/// prints "XDG_RUNTIME_DIR is invalid or not set" on every renderer start. With no display
/// there is nothing for that layer to select by, so it is turned off (its documented switch).
#[allow(unsafe_code)]
fn quiet_vulkan_device_select() {
    let no_session =
        std::env::var_os("XDG_RUNTIME_DIR").is_none_or(|dir| !std::path::Path::new(&dir).is_dir());
    if no_session && std::env::var_os("NODEVICE_SELECT").is_none() {
        // SAFETY: the first statement of `main`, before any thread exists, so nothing reads the
        // environment concurrently.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}
