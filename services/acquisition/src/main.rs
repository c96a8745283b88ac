//! The `roadprof-acquisition` binary; see the library docs for what it does.

fn main() {
    std::process::exit(roadprof_acquisition::cli_main(std::env::args()));
}
