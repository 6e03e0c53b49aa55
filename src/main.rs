fn main() {
    restore_sigpipe();
    if let Err(e) = radarmoseve::cli::run(std::env::args_os()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// Rust ignores SIGPIPE, so `radarmoseve pipeline | head` would panic on the next print;
/// the default action ends the process quietly, as other command-line tools do.
fn restore_sigpipe() {
    #[cfg(unix)]
    {
        const SIGPIPE: i32 = 13;
        const SIG_DFL: usize = 0;
        extern "C" {
            fn signal(signum: i32, handler: usize) -> usize;
        }
        // SAFETY: resetting a signal to its default disposition at start-up.
        unsafe {
            signal(SIGPIPE, SIG_DFL);
        }
    }
}
