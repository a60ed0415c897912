//! What a run does on SIGINT (Ctrl-C).

/// On SIGINT (Ctrl-C), says how to resume and exits with status 130. Everything the run wrote is
/// on disk by then (its record at the start; each label in the ledger, committed before it is
/// answered), so nothing is lost: `--resume` replays what was bought.
pub fn exit_on_interrupt(out: &std::path::Path) {
    let out = out.display().to_string();
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        else {
            return;
        };
        if rt.block_on(tokio::signal::ctrl_c()).is_ok() {
            eprintln!(
                "\ninterrupted: what the run bought is kept; to continue it, run the same command \
                 with --resume (--out {out})"
            );
            std::process::exit(130);
        }
    });
}
