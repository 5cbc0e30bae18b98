"""policy_node's parameters at run time: declared from :func:`~robossm_ros.nodes.params.parameters`,
checked before rclpy sees a request, and a change applied all or nothing.

A request is refused, with a reason naming the parameter and what it expects, when rclpy would refuse it
with a bare one ("expected '3' got '4'", "undeclared parameter(s): []", "out of range") and when it sets a
parameter that configure reads while the node is configured. A change of the prompt (bags, gamma,
instruction) is computed in one :meth:`~robossm_ros.nodes.prompt.PromptManager.update` that leaves the
prompt untouched on error; the timers and the recorder change only once that succeeded.
"""
from __future__ import annotations

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter

from robossm_ros.models.conditioning import serving_gamma
from robossm_ros.nodes.declare import declare_parameters, first_problem, request_refusal
from robossm_ros.nodes.params import bag_list, parameters, validate_parameter
from robossm_ros.nodes.prompt import instruction_embedding

NS = 1_000_000_000
PROMPT = ("prompt_bags", "gamma", "instruction")


class PolicyParameters:
    """Declares policy_node's parameters on ``node`` and answers for them.

    Args:
        node: the PolicyNode (its ``control``, ``recorder`` and ``configured`` are read, its
            ``prompt_changed`` and ``set_diagnostics_period`` called).
    """

    def __init__(self, node):
        self._node = node
        self._clearing = False  # ~/clear_prompt is setting prompt_bags to []
        declare_parameters(node, parameters(), validate_parameter)
        self._when = {p.name: p.when for p in parameters()}

    def __call__(self, name: str):
        """The parameter's current value."""
        return self._node.get_parameter(name).value

    def check_all(self) -> None:
        """Every value configure reads, checked first.

        Raises:
            ValueError: naming the first parameter whose value is refused.
        """
        bad = first_problem(self._node, parameters(), validate_parameter)
        if bad:
            raise ValueError(bad)

    def refusal(self, parameter_list) -> SetParametersResult | None:
        """Why a request must be refused before rclpy sees it (logged), or None."""
        node = self._node
        state = "active" if node.control.active else "inactive"

        def busy(name: str) -> str | None:
            if node.configured and self._when.get(name) == "configure":
                return (f"read by configure; {node.get_name()} is {state}: deactivate and cleanup, set it, "
                        f"configure again")
            return None

        bad = request_refusal(node, parameter_list, validate_parameter, busy)
        if not bad:
            return None
        node.get_logger().warning(f"parameter change refused: {bad}")
        return SetParametersResult(successful=False, reason=bad)

    def clear_prompt(self) -> SetParametersResult:
        """Set prompt_bags to [], dropping every demonstration (live recordings too)."""
        self._clearing = True
        try:
            return self._node.set_parameters([Parameter("prompt_bags", Parameter.Type.STRING_ARRAY, [])])[0]
        finally:
            self._clearing = False

    def on_set(self, params) -> SetParametersResult:
        """The set-parameters callback: apply a (possibly multi-parameter) change atomically."""
        new = {p.name: p.value for p in params}
        for name, value in new.items():
            bad = validate_parameter(name, value)
            if bad:
                return SetParametersResult(successful=False, reason=bad)
        node = self._node
        if not node.configured:  # nothing loaded yet: configure reads the values
            return SetParametersResult(successful=True)
        try:
            self._change_prompt(new)
        except Exception as exc:  # a bad bag, an empty instruction: refused, the prompt stays as it was
            names = ", ".join(n for n in PROMPT if n in new)
            reason = f"{names}: {type(exc).__name__}: {exc} (nothing was changed)"
            node.get_logger().warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        control = node.control
        if "max_obs_age_s" in new:
            control.sync.max_age_ns = int(new["max_obs_age_s"] * NS)
        if "control_rate_hz" in new:
            control.set_rate(new["control_rate_hz"])
        if "diagnostics_period_s" in new:
            node.set_diagnostics_period(new["diagnostics_period_s"])
        if "record_max_steps" in new:
            node.recorder.max_steps = int(new["record_max_steps"])  # the cap of this and later recordings
        return SetParametersResult(successful=True)

    def _change_prompt(self, new: dict) -> None:
        """One prompt update for the bags, gamma and instruction in ``new`` (none: nothing happens)."""
        control = self._node.control
        change = {}
        if "prompt_bags" in new:
            if self._clearing:
                change["clear"] = True
            else:
                change["sources"] = bag_list(new["prompt_bags"])
        gamma = serving_gamma(control.policy, new["gamma"]) if "gamma" in new else control.prompt.gamma
        if gamma != control.prompt.gamma:
            change["gamma"] = gamma
        if "instruction" in new and control.policy.config.use_language:
            bags = change.get("sources", bag_list(self("prompt_bags")))
            change["language"], text = instruction_embedding(new["instruction"], bags)
        if change:
            msg = control.prompt.update(**change)
            if "language" in change:
                msg = f"instruction {text!r}: {msg}"
            self._node.prompt_changed(msg)
