//! `ckbot`: the command line of the CKBot swarm runtime (see `launch::cli`).

fn main() -> std::process::ExitCode {
    launch::main_entry()
}
