//! When search rounds happen (Algorithm 1 of the paper).
//!
//! Counting convention: `m` is the number of environment steps taken so far, counted from 1
//! and incremented *after* a step has been taken (and after that step's gradient updates,
//! as in Algorithm 1: interact, update, then test the schedule). So the check after the
//! very first step uses `m = 1`, and `m = 0` (no step taken yet) is never due.
//!
//! A round is due at `m` when `m >= start` and `(m - start) % period == 0`. With the paper's
//! `start = 150_000`, `period = 10_000` the rounds happen after steps 150000, 160000, ....
//! With `start = 0` the first round is after step `period` (step 0 does not exist).
//! `period == 0` means "never" (the config rejects it; these helpers do not panic on it).

/// Whether a search round is due after `env_steps` steps (see the module docs).
pub fn is_due(env_steps: u64, start: u64, period: u64) -> bool {
    env_steps >= 1 && period != 0 && env_steps >= start && (env_steps - start).is_multiple_of(period)
}

/// The first step count strictly greater than `env_steps` at which a round is due, or
/// `None` if `period == 0` or it would overflow `u64`.
pub fn next_due(env_steps: u64, start: u64, period: u64) -> Option<u64> {
    if period == 0 {
        return None;
    }
    let after = env_steps.checked_add(1)?;
    let first = start.max(1);
    if after <= first {
        // The first due step >= `first`: start itself if start >= 1, else `period`.
        return Some(if start >= 1 { start } else { period });
    }
    // after > first >= 1 and after > start: round up to the next start + k * period.
    let k = (after - start).div_ceil(period);
    start.checked_add(k.checked_mul(period)?)
}

/// Number of rounds that have been due at step counts `1..=env_steps`.
pub fn rounds_due_through(env_steps: u64, start: u64, period: u64) -> u64 {
    if period == 0 || env_steps == 0 || env_steps < start {
        return 0;
    }
    let n = (env_steps - start) / period + 1;
    // With start = 0 the step m = 0 is not counted.
    if start == 0 {
        n - 1
    } else {
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_schedule() {
        let (s, p) = (150_000, 10_000);
        assert!(!is_due(149_999, s, p));
        assert!(is_due(150_000, s, p));
        assert!(!is_due(150_001, s, p));
        assert!(is_due(160_000, s, p));
        assert!(!is_due(155_000, s, p));
        assert_eq!(next_due(0, s, p), Some(150_000));
        assert_eq!(next_due(149_999, s, p), Some(150_000));
        assert_eq!(next_due(150_000, s, p), Some(160_000));
        assert_eq!(next_due(150_001, s, p), Some(160_000));
        assert_eq!(rounds_due_through(149_999, s, p), 0);
        assert_eq!(rounds_due_through(150_000, s, p), 1);
        assert_eq!(rounds_due_through(1_000_000, s, p), 86);
    }

    #[test]
    fn brute_force_agreement() {
        for &(s, p) in &[(0u64, 1u64), (0, 3), (1, 1), (5, 4), (7, 1), (10, 10), (3, 7)] {
            let mut count = 0;
            for m in 0..200u64 {
                if is_due(m, s, p) {
                    count += 1;
                }
                assert_eq!(rounds_due_through(m, s, p), count, "s={s} p={p} m={m}");
                let brute = (m + 1..400).find(|&x| is_due(x, s, p));
                assert_eq!(next_due(m, s, p), brute, "s={s} p={p} m={m}");
            }
            assert!(!is_due(0, s, p));
        }
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        assert!(!is_due(10, 0, 0));
        assert_eq!(next_due(10, 0, 0), None);
        assert_eq!(rounds_due_through(10, 0, 0), 0);
        assert_eq!(next_due(u64::MAX, 0, 1), None);
        assert_eq!(next_due(u64::MAX - 1, 0, 1), Some(u64::MAX));
        assert_eq!(next_due(u64::MAX - 3, 1, u64::MAX), None);
        assert!(is_due(u64::MAX, u64::MAX, 5));
    }
}
