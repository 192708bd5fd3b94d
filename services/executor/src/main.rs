//! `executor --station <file> --service <name> [--mode policy|teleop|hold] [--request-after 10]
//! [--blend none|linear|exponential] [--blend-tau 5] [--rate-hz 15] [--starvation-ms 1000]
//! [--teleop-timeout-ms 200] [--live-instance 1]`: the action scheduler.

use anyhow::{Context, bail};
use executor::{Blend, Executor, SchedulerConfig, period_ns_of, run_loop};
use station_msgs::{ExecutorMode, ServiceState};
use std::process::ExitCode;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("executor: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn parse_args(extra: &[String]) -> anyhow::Result<SchedulerConfig> {
    let mut config = SchedulerConfig::default();
    let (mut blend, mut tau) = ("linear".to_string(), 5.0);
    let mut args = extra.iter();
    while let Some(arg) = args.next() {
        let mut value = || {
            args.next()
                .with_context(|| format!("{arg} needs a value"))
                .cloned()
        };
        match arg.as_str() {
            "--mode" => {
                config.mode = match value()?.as_str() {
                    "policy" => ExecutorMode::Policy,
                    "teleop" => ExecutorMode::Teleop,
                    "hold" => ExecutorMode::Hold,
                    other => bail!("--mode {other:?}: expected policy, teleop or hold"),
                }
            }
            "--request-after" => config.request_after = number(arg, &value()?)?,
            "--blend" => blend = value()?,
            "--blend-tau" => tau = number(arg, &value()?)?,
            "--rate-hz" => {
                let hz: f64 = number(arg, &value()?)?;
                if !(hz > 0.0 && hz.is_finite()) {
                    bail!("--rate-hz {hz} must be positive");
                }
                config.period_ns = period_ns_of(hz);
            }
            "--starvation-ms" => {
                config.starvation_ns = number::<u64>(arg, &value()?)? * 1_000_000;
            }
            "--teleop-timeout-ms" => {
                config.teleop_timeout_ns = number::<u64>(arg, &value()?)? * 1_000_000;
            }
            "--live-instance" => config.live_instance = number(arg, &value()?)?,
            other => bail!(
                "unknown argument {other:?} (expected --mode, --request-after, --blend, \
                 --blend-tau, --rate-hz, --starvation-ms, --teleop-timeout-ms, --live-instance)"
            ),
        }
    }
    config.blend = match blend.as_str() {
        "none" => Blend::None,
        "linear" => Blend::Linear,
        "exponential" => Blend::Exponential { tau_actions: tau },
        other => bail!("--blend {other:?}: expected none, linear or exponential"),
    };
    config.validate()?;
    Ok(config)
}

fn number<T: std::str::FromStr>(arg: &str, text: &str) -> anyhow::Result<T>
where
    T::Err: std::error::Error + Send + Sync + 'static,
{
    text.parse()
        .with_context(|| format!("{arg} {text:?} is not a number"))
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let config =
        parse_args(&ctx.args.extra).with_context(|| format!("service {} args", ctx.spec.name))?;
    let mut executor = Executor::new(&ctx.ipc, config)?;
    ctx.health.ready();
    let result = run_loop(&mut executor, &mut ctx.health, None);
    ctx.health.set_state(ServiceState::Stopping);
    result?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(list: &[&str]) -> anyhow::Result<SchedulerConfig> {
        parse_args(&list.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    }

    #[test]
    fn arguments_set_the_config() {
        let c = parse(&[
            "--mode",
            "policy",
            "--request-after",
            "8",
            "--blend",
            "exponential",
            "--blend-tau",
            "3",
            "--rate-hz",
            "10",
            "--starvation-ms",
            "500",
        ])
        .unwrap();
        assert_eq!(c.mode, ExecutorMode::Policy);
        assert_eq!(c.request_after, 8);
        assert_eq!(c.blend, Blend::Exponential { tau_actions: 3.0 });
        assert_eq!(c.period_ns, 100_000_000);
        assert_eq!(c.starvation_ns, 500_000_000);
        assert_eq!(parse(&[]).unwrap(), SchedulerConfig::default());
    }

    #[test]
    fn bad_arguments_are_named() {
        for (args, word) in [
            (&["--mode", "fly"][..], "--mode"),
            (&["--request-after", "49"], "request-after"),
            (&["--blend", "cubic"], "--blend"),
            (&["--blend", "exponential", "--blend-tau", "0"], "tau"),
            (&["--rate-hz", "x"], "--rate-hz"),
            (&["--loud"], "--loud"),
        ] {
            let e = format!("{:#}", parse(args).unwrap_err());
            assert!(e.contains(word), "{args:?}: {e}");
        }
    }
}
