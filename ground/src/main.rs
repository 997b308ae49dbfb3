//! `ground`: the airdata ground station. Thin: parses arguments and calls the library.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(name = "ground", version, about = "airdata ground station")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check a flight log and show what it contains (channels, rates, warnings).
    LogInfo {
        /// Flight log: CSV v1 (plain or gzip), PX4 ULog or ArduPilot DataFlash, told apart
        /// by content.
        #[arg(long)]
        log: PathBuf,
    },
    /// Convert a PX4 ULog or ArduPilot DataFlash log (or a CSV) to CSV v1; prints a JSON
    /// summary.
    Convert {
        /// Input log (any supported format).
        #[arg(long)]
        log: PathBuf,
        /// Output CSV v1 file.
        #[arg(long)]
        out: PathBuf,
        /// Full-scale aileron, elevator and rudder deflections, degrees (`20,25,25`): the
        /// logged control demands become surface angles (without them, none is mapped).
        #[arg(long = "surface-throws-deg")]
        surface_throws: Option<airdata::aplog::SurfaceThrows>,
    },
    /// Run every applicable estimator over a flight log and report errors against truth.
    Eval(ground::eval_cmd::EvalArgs),
    /// Find where the model and a measured flight disagree, name the missing effect, write
    /// the corrected model.
    Diagnose(ground::diagnose_cmd::DiagnoseArgs),
    /// Identify a baseline aircraft model (its forces) from a reference flight and write it
    /// as an aircraft file, against which later flights are diagnosed.
    Identify(ground::identify_cmd::IdentifyArgs),
    /// Run the cross-checking ground station and its HTTP/JSON API.
    Serve(ground::ServeArgs),
    /// One process, no external server: simulated vehicles, onboard pipelines, the station
    /// and its API.
    Demo(ground::DemoArgs),
    /// Make a certificate authority, certificates and Zenoh configurations (mutual TLS and
    /// an access-control list) for a router, this ground station and its vehicles.
    SecureSetup(ground::secure::SetupArgs),
    /// Repair recordings cut short by a crash (a folder: those a crash left open; a file:
    /// that file): every message that decodes is kept and the footer written.
    Repair {
        /// Recordings (.rrd) or folders of recordings.
        #[arg(required = true)]
        paths: Vec<PathBuf>,
    },
    /// Run a Zenoh router (e.g. on the configuration `secure-setup` wrote).
    Router(onboard::ZenohArgs),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        // logs go to stderr: stdout carries only the command's output
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new(
                    "info,zenoh=warn,re_chunk_store=warn,re_sdk=warn",
                )
            }),
        )
        .init();
    match Cli::parse().command {
        Command::Demo(args) => {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            rt.block_on(async {
                let listener = tokio::net::TcpListener::bind(args.http).await?;
                let addr = listener.local_addr()?;
                println!(
                    "airdata demo: {} simulated vehicles flying {}\n  dashboard  http://{addr}/\n  API        http://{addr}/api/vehicles (OpenAPI: /api/openapi.json)\n  recordings {}\nCtrl-C stops.",
                    args.vehicles,
                    args.scenario,
                    if args.no_record { "off".to_string() } else { format!("{}/", args.record.display()) },
                );
                ground::demo(&args, listener, onboard::stop_signal()).await
            })?;
        }
        Command::Serve(args) => {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            rt.block_on(async {
                let zc = args.zenoh.config()?;
                onboard::zconfig::warn_if_open(&zc, "ground");
                let session = zenoh::open(zc)
                    .await
                    .map_err(|e| anyhow::anyhow!("cannot open zenoh session: {e}"))?;
                let listener = tokio::net::TcpListener::bind(args.http).await?;
                println!("ground station API on http://{}", listener.local_addr()?);
                ground::serve(session, listener, args.options()?, onboard::stop_signal()).await
            })?;
        }
        Command::Repair { paths } => ground::repair_cmd(&paths)?,
        Command::SecureSetup(args) => {
            let setup = ground::secure::setup(&args)?;
            println!("router:  --zenoh-config {}", setup.router.display());
            println!("ground:  --zenoh-config {}", setup.ground.display());
            for (v, p) in &setup.vehicles {
                println!("{v}: --zenoh-config {}", p.display());
            }
        }
        Command::Router(zenoh) => {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            rt.block_on(async {
                let zc = zenoh.config()?;
                onboard::zconfig::warn_if_open(&zc, "router");
                ground::secure::router(zc, onboard::stop_signal())
                    .await
                    .map_err(|e| anyhow::anyhow!("zenoh router: {e}"))
            })?;
        }
        Command::Diagnose(args) => {
            let r = ground::diagnose_cmd::run_diagnose(&args)?;
            match args.format {
                ground::eval_cmd::Format::Table => {
                    print!("{}", ground::diagnose_cmd::format_table(&r));
                    println!("report: {}", args.out.join("report.md").display());
                }
                ground::eval_cmd::Format::Json => println!("{}", serde_json::to_string_pretty(&r)?),
            }
        }
        Command::Identify(args) => {
            let r = ground::identify_cmd::run_identify(&args)?;
            match args.format {
                ground::eval_cmd::Format::Table => {
                    print!("{}", ground::identify_cmd::format_table(&r))
                }
                ground::eval_cmd::Format::Json => println!("{}", serde_json::to_string_pretty(&r)?),
            }
        }
        Command::LogInfo { log } => print!("{}", ground::log_info(&log)?),
        Command::Convert {
            log,
            out,
            surface_throws,
        } => {
            let c = ground::convert::convert(&log, &out, surface_throws)?;
            println!("{}", serde_json::to_string(&c)?);
        }
        Command::Eval(args) => {
            let e = ground::eval_cmd::run_eval(&args)?;
            match args.format {
                ground::eval_cmd::Format::Table => print!("{}", ground::eval_cmd::format_table(&e)),
                ground::eval_cmd::Format::Json => println!("{}", serde_json::to_string_pretty(&e)?),
            }
        }
    }
    Ok(())
}
