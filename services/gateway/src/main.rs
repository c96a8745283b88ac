//! The `roadprof-gateway` binary; see [`roadprof_gateway::cli`] for what it does.

fn main() {
    std::process::exit(roadprof_gateway::cli::cli_main(std::env::args()));
}
