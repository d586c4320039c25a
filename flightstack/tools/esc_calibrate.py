"""`flightstack esc-calibrate`: teach the ESCs the pulse range through the same PCA9685 the stack flies with.

Procedure (BLHeli_S, as ESC manuals and ArduPilot's ESC calibration describe it): props off, ESCs unpowered -> command the maximum pulse -> power the
ESCs -> calibration beeps (the ESC saw 100 % throttle while arming) -> command the minimum pulse -> confirmation
beeps -> done. Doing it through the flight PCA9685 also teaches the ESCs its oscillator error (the PCA9685's
internal oscillator is off by a few per cent, so its pulse widths are too; ESCs calibrated through it learn them).

Which range: the thrust curve (flightstack/actuate/thrust_curve.py) puts zero thrust at `output.pulse_min_us` and full
thrust at `output.pulse_max_us`, so those are the two end points taught by default; the disarmed pulse
(`output.disarmed_pulse_us`, below the minimum) is then "below zero throttle" for the ESC. BLHeli_S needs
max - min >= 140 µs.

SAFETY: while the maximum pulse is commanded, an ESC that is already powered and armed runs its motor at FULL
THROTTLE. Hence the typed "props off" confirmation, the "ESCs unpowered" confirmation before anything is written,
and the try/finally that always ends with the disarmed pulse (`pwm.safe()`), also on Ctrl-C.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.pca9685 import Pca9685

BLHELI_MIN_RANGE_US = 140.0  # BLHeli_S: the calibration range max - min must be at least 140 µs
MAX_HOLD_S = 0.5  # hold the max pulse this long before asking for power: several PWM frames are out (s)
MIN_HOLD_S = 4.0  # after switching to the min pulse: the ESC's confirmation beeps (s)

PROPS_OFF_WORD = "props off"
PROMPT_PROPS = f'Remove ALL propellers. Type "{PROPS_OFF_WORD}" to confirm: '
PROMPT_UNPOWERED = 'Disconnect the ESC/motor battery (ESCs unpowered; the Pi stays on). Type "unpowered": '
PROMPT_POWER = ('Now connect the ESC battery and wait for the calibration beeps (the ESCs see full throttle). '
                'Type "beeps" when you heard them: ')


@dataclass
class CalibrationResult:
    ok: bool
    refused: bool = False
    reason: str = ""
    steps: list[tuple[str, float | None]] = field(default_factory=list)  # (step, pulse µs or None) in order


def console_confirm(input_fn: Callable[[str], str] = input) -> Callable[[str], bool]:
    """A `confirm` for the terminal: the prompt names the word to type in double quotes; True iff it is typed
    exactly (case and surrounding blanks ignored). EOF (no terminal) counts as no."""

    def confirm(prompt: str) -> bool:
        m = re.search(r'"([^"]+)"', prompt)
        expected = m.group(1).strip().lower() if m else "yes"
        try:
            answer = input_fn(prompt)
        except EOFError:
            return False
        return answer.strip().lower() == expected

    return confirm


def calibrate(pwm: Pca9685, pulse_min_us: float, pulse_max_us: float, confirm: Callable[[str], bool],
              sleep_s: Callable[[float], None], say: Callable[[str], None], dry_run: bool = False,
              *, props_off_confirmed: bool = False, max_hold_s: float = MAX_HOLD_S,
              min_hold_s: float = MIN_HOLD_S) -> CalibrationResult:
    """Run the ESC calibration on every motor channel of `pwm`.

    pwm: the PCA9685 driver (opened here if it is not open; not touched at all in dry-run).
    pulse_min_us, pulse_max_us: the range to teach (µs); min < max < PWM period, max - min >= 140 µs.
    confirm(prompt) -> bool: asks the operator; False at any step aborts (nothing more is commanded).
    sleep_s: blocking wait (s). say: progress output. dry_run: print each step, touch no hardware, no waits.
    props_off_confirmed: the operator already asserted "props off" (--yes-props-off): that prompt is skipped.
    Raises ValueError for an impossible range (before anything is written).
    """
    if not pulse_min_us < pulse_max_us:
        raise ValueError(f"pulse_min_us ({pulse_min_us:g}) must be < pulse_max_us ({pulse_max_us:g})")
    if pulse_max_us - pulse_min_us < BLHELI_MIN_RANGE_US:
        raise ValueError(f"calibration range {pulse_max_us - pulse_min_us:g} us is below the "
                         f"{BLHELI_MIN_RANGE_US:g} us BLHeli_S minimum")
    if pulse_max_us >= pwm.period_us:
        raise ValueError(f"pulse_max_us {pulse_max_us:g} does not fit the {pwm.period_us:.0f} us PWM period "
                         f"at {pwm.frequency_hz:.1f} Hz")
    result = CalibrationResult(ok=False)
    chans = ",".join(str(c) for c in pwm.channels)
    tag = "[dry-run] " if dry_run else ""

    def command(step: str, pulse_us: float) -> None:
        result.steps.append((step, pulse_us))
        say(f"{tag}{step}: {pulse_us:g} us on channels {chans} "
            f"({pwm.counts_for(pulse_us)} counts at {pwm.frequency_hz:.1f} Hz)")
        if not dry_run and not pwm.write_pulses((pulse_us,) * len(pwm.channels)):
            raise RuntimeError(f"PCA9685 did not acknowledge the {step} write")

    def wait(step: str, seconds: float) -> None:
        result.steps.append((step, None))
        say(f"{tag}{step}: waiting {seconds:g} s")
        if not dry_run:
            sleep_s(seconds)

    def ask(step: str, prompt: str) -> bool:
        result.steps.append((step, None))
        if confirm(prompt):
            return True
        result.refused = True
        result.reason = f"not confirmed: {step}"
        say(f"{tag}aborted: {step} not confirmed")
        return False

    if props_off_confirmed:
        result.steps.append(("props off (--yes-props-off)", None))
    elif not ask("props off", PROMPT_PROPS):
        return result  # nothing has been written
    if not ask("ESCs unpowered", PROMPT_UNPOWERED):
        return result
    try:
        if not dry_run and not pwm.is_open:
            pwm.open()  # programs the PWM rate; writes the disarmed pulse (ESCs unpowered: nothing happens)
        command("max pulse", pulse_max_us)
        wait("max pulse latched", max_hold_s)
        if not ask("calibration beeps", PROMPT_POWER):
            return result
        command("min pulse", pulse_min_us)
        wait("confirmation beeps", min_hold_s)
        result.ok = True
        say(f"{tag}calibrated: {pulse_min_us:g}..{pulse_max_us:g} us. Disconnect the battery before refitting props.")
    finally:
        if not dry_run and pwm.is_open:
            result.steps.append(("disarmed pulse", pwm.disarmed_pulse_us))
            # SAFETY: every exit path after the first write ends at the disarmed pulse (also on Ctrl-C)
            if pwm.safe():
                say(f"disarmed pulse {pwm.disarmed_pulse_us:g} us on channels {chans}")
            else:
                say("WARNING: the disarmed pulse was not acknowledged: disconnect the ESC battery now")
                result.ok = False
        elif dry_run:
            result.steps.append(("disarmed pulse", pwm.disarmed_pulse_us))
            say(f"{tag}disarmed pulse: {pwm.disarmed_pulse_us:g} us on channels {chans}")
    return result
