//! The machine a benchmark ran on. Our machines differ (some have AVX-512, some only AVX2) and
//! share their CPUs with others, so every benchmark says which CPU, which extensions, how many
//! logical CPUs and what load it ran beside; figures from different machines are not compared.

use serde::Serialize;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Machine {
    pub cpu_model: String,
    pub logical_cpus: usize,
    pub avx2: bool,
    pub avx512f: bool,
    pub fma: bool,
    /// 1, 5 and 15 minute load averages when it was read.
    pub load_average: [f64; 3],
}

impl Machine {
    /// This machine, now.
    pub fn now() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu_model = cpuinfo
            .lines()
            .find_map(|l| l.strip_prefix("model name").and_then(|r| r.split_once(':')).map(|(_, m)| m.trim().to_string()))
            .unwrap_or_else(|| "unknown CPU".into());
        let mut load_average = [f64::NAN; 3];
        if let Ok(l) = std::fs::read_to_string("/proc/loadavg") {
            for (slot, v) in load_average.iter_mut().zip(l.split_whitespace()) {
                *slot = v.parse().unwrap_or(f64::NAN);
            }
        }
        #[cfg(target_arch = "x86_64")]
        let (avx2, avx512f, fma) = (
            std::arch::is_x86_feature_detected!("avx2"),
            std::arch::is_x86_feature_detected!("avx512f"),
            std::arch::is_x86_feature_detected!("fma"),
        );
        #[cfg(not(target_arch = "x86_64"))]
        let (avx2, avx512f, fma) = (false, false, false);
        Self {
            cpu_model,
            logical_cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            avx2,
            avx512f,
            fma,
            load_average,
        }
    }
}

impl std::fmt::Display for Machine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let yes = |b: bool| if b { "yes" } else { "no" };
        let [a, b, c] = self.load_average;
        write!(
            f,
            "machine: {}, {} logical CPUs, AVX2 {}, AVX-512 {}, FMA {}, load average {a:.2} {b:.2} {c:.2}",
            self.cpu_model,
            self.logical_cpus,
            yes(self.avx2),
            yes(self.avx512f),
            yes(self.fma)
        )
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn this_machine_is_described() {
        let m = super::Machine::now();
        let line = m.to_string();
        assert!(m.logical_cpus >= 1, "{line}");
        assert!(line.starts_with("machine: ") && line.contains("AVX-512"), "{line}");
    }
}
