//! The `roadprof-classifier` binary; see the library docs for what it does.

fn main() {
    std::process::exit(roadprof_classifier::cli_main(std::env::args()));
}
