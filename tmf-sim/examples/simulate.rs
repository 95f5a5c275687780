//! Stand-alone driver for testing: `cargo run -p tmf-sim --release --example simulate -- --out DIR --frames N --seed S`.

use clap::Parser;

#[derive(Parser)]
#[command(
    name = "simulate",
    about = "Generate a TMF synthetic dataset (tmf-sim)"
)]
struct Cli {
    #[command(flatten)]
    args: tmf_sim::cli::SimulateArgs,
}

fn main() {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e)
            if matches!(
                e.kind(),
                clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion
            ) =>
        {
            e.exit()
        }
        Err(e) => {
            // One line: clap's first paragraph names the bad flag and value (usage and hints follow).
            let msg = e.to_string();
            let head: Vec<&str> = msg
                .lines()
                .take_while(|l| !l.trim().is_empty())
                .map(str::trim)
                .collect();
            eprintln!("{}", head.join(" "));
            std::process::exit(2);
        }
    };
    if let Err(e) = tmf_sim::cli::run(&cli.args) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
