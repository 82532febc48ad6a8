"""The key space of one rig (DESIGN §4)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Keys:
    rig_id: str

    @property
    def root(self) -> str:
        return f"agrt/{self.rig_id}"

    def setpoint(self, arm: str) -> str:
        return f"{self.root}/{arm}/setpoint"

    def state(self, arm: str) -> str:
        return f"{self.root}/{arm}/state"

    def info(self, arm: str) -> str:
        return f"{self.root}/{arm}/info"

    def control(self, arm: str) -> str:
        return f"{self.root}/{arm}/control"

    def alive(self, arm: str) -> str:
        return f"{self.root}/{arm}/alive"

    @property
    def estop(self) -> str:
        return f"{self.root}/estop"

    def camera_rgbd(self, name: str) -> str:
        return f"{self.root}/camera/{name}/rgbd"

    def camera_stereo(self, name: str) -> str:
        return f"{self.root}/camera/{name}/stereo"

    @property
    def runtime_status(self) -> str:
        return f"{self.root}/runtime/status"

    @property
    def runtime_alive(self) -> str:
        return f"{self.root}/runtime/alive"

    @property
    def streamer_plan(self) -> str:
        return f"{self.root}/streamer/plan"

    @property
    def streamer_command(self) -> str:
        return f"{self.root}/streamer/command"

    @property
    def streamer_status(self) -> str:
        return f"{self.root}/streamer/status"

    @property
    def streamer_alive(self) -> str:
        return f"{self.root}/streamer/alive"

    @property
    def policy(self) -> str:
        return f"{self.root}/policy"
