"""The physics variants that benchmarks.validation.fidelity runs against the authors' Webots logs:
named, documented parameter sets, none fitted to the logs, and the spring-damper that an ODE
constraint's (ERP, CFM) amounts to.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from dynamics import ContactParams, ServoParams
from dynamics.contact import WEBOTS_SOFT_CFM, WEBOTS_SOFT_ERP, WEBOTS_STEP

__all__ = ["WEBOTS_ERP", "K_SOFT", "C_SOFT", "Variant", "VARIANTS", "ode_spring"]

# The authors' world (Webots R2025a, ODE): basic time step 32 ms (WorldInfo default), ERP 0.62
# and CFM 1e-5 (WorldInfo), one ContactProperties with coulombFriction 12 and softCFM 1e-5;
# it sets no softERP, so contacts use the ContactProperties default softERP 0.2 (and the
# defaults bounce 0.5 above bounceVelocity 0.01 m/s). The values the physics uses are kept by
# dynamics.contact (step, softERP, softCFM) and dynamics.servo (CFM); the world's ERP, which
# applies to joints, not contacts, only by this comparison.
WEBOTS_ERP = 0.62


def ode_spring(erp: float, cfm: float, h: float = WEBOTS_STEP) -> tuple[float, float]:
    """The spring-damper an ODE constraint with (ERP, CFM) at step h amounts to: (k, c) with
    k = ERP / (h CFM), c = (1 - ERP) / CFM (ODE manual, "Joint error and the ERP")."""
    return erp / (h * cfm), (1.0 - erp) / cfm


@dataclass(frozen=True)
class Variant:
    name: str
    what: str
    contact: ContactParams = field(default_factory=ContactParams)
    servo: ServoParams = field(default_factory=ServoParams)
    base: str = "project"    # the named set (dynamics.parameters) the parameters change

    def texts(self) -> tuple[str, str]:
        """(contact, servo) as a trial configuration names them (dynamics.parameters): the base
        set, then the fields that differ from it, exactly; friction is the trial's own setting."""
        webots = self.base == "webots"
        out = []
        for params, default in ((self.contact, ContactParams.webots() if webots else ContactParams()),
                                (self.servo, ServoParams.webots() if webots else ServoParams())):
            out.append(",".join([self.base] + [f"{f.name}={str(v).lower() if isinstance(v, bool) else repr(v)}"
                                               for f in dataclasses.fields(params) if f.name != "friction"
                                               and (v := getattr(params, f.name)) != getattr(default, f.name)]))
        return out[0], out[1]

    def changes(self) -> str:
        """The parameters that differ from the project's defaults, as `name=value` pairs."""
        out = []
        for params, default in ((self.contact, ContactParams()), (self.servo, ServoParams())):
            out += [f"{f.name}={getattr(params, f.name):.4g}" for f in dataclasses.fields(params)
                    if getattr(params, f.name) != getattr(default, f.name)]
        return ", ".join(out) or "project defaults"


K_SOFT, C_SOFT = ode_spring(WEBOTS_SOFT_ERP, WEBOTS_SOFT_CFM)
K_WORLD, C_WORLD = ode_spring(WEBOTS_ERP, WEBOTS_SOFT_CFM)
VARIANTS = {
    "ours": Variant("ours", "whole-body contact, the project's own contact and servo sets (the default for "
                    "robots other than the Mantis)"),
    "ours-feet": Variant("ours-feet", "foot-only contact (the physics before whole-body contact), "
                         "the project's defaults otherwise", ContactParams(whole_body=False)),
    "webots-contact": Variant(
        "webots-contact", "whole-body contact, normal spring-damper from the contact's softERP 0.2 "
        "(Webots default) and softCFM 1e-5 at 32 ms",
        ContactParams(stiffness=K_SOFT, damping=C_SOFT)),
    "webots-erp": Variant(
        "webots-erp", "whole-body contact, normal spring-damper from the world's ERP 0.62 and "
        "softCFM 1e-5 at 32 ms (the world's ERP in place of the contact's softERP)",
        ContactParams(stiffness=K_WORLD, damping=C_WORLD)),
    "webots": Variant(
        "webots", "the Mantis's default: ContactParams.webots() and ServoParams.webots(), whole-body contact, softERP 0.2 "
        "and softCFM 1e-5 at 32 ms, and the motor's velocity row as a loop of gain 1 / CFM",
        ContactParams.webots(), ServoParams.webots(), "webots"),
}
