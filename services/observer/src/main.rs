//! The `roadprof-observer` binary; see the library docs for what it does.

fn main() {
    std::process::exit(roadprof_observer::cli_main(std::env::args()));
}
