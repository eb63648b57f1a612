"""Type stubs of the Rust core (``softq_gym._softq``)."""

from typing import Any, Dict, List, Optional, Tuple

GAIT_TERMS: List[str]
PACKAGED_ROBOT: str
__version__: str

def expert_action(t: float) -> List[float]: ...

class SoftqCore:
    def __init__(
        self,
        robot: Optional[str] = None,
        action_space: str = "trot4",
        noise: bool = True,
        binary_contacts: bool = False,
        append_last_action: bool = True,
        expert_steps: int = 0,
        v_ref: float = 0.2,
        eps4: float = 10.0,
        lateral_penalty: bool = False,
        gains: str = "training",
    ) -> None: ...
    @staticmethod
    def surrogate(
        model: str,
        data: str,
        robot: Optional[str] = None,
        noise: bool = True,
        append_last_action: bool = True,
        v_ref: float = 0.2,
        eps4: float = 10.0,
        lateral_penalty: bool = False,
    ) -> "SoftqCore": ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def ts(self) -> float: ...
    def reset(self, seed: int) -> List[float]: ...
    def step(self, action: List[float]) -> Tuple[List[float], float, bool, Dict[str, Any]]: ...
    def metrics(self) -> Dict[str, Any]: ...
    def render_rgb(self, width: int, height: int) -> bytes: ...

class SurrogateBatchCore:
    def __init__(
        self,
        model: str,
        data: str,
        lanes: int,
        robot: Optional[str] = None,
        noise: bool = True,
        append_last_action: bool = True,
        v_ref: float = 0.2,
        eps4: float = 10.0,
        lateral_penalty: bool = False,
    ) -> None: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def lanes(self) -> int: ...
    def reset_lane(self, i: int, seed: int) -> List[float]: ...
    def step_all(self, actions: List[List[float]]) -> Tuple[List[List[float]], List[float], List[bool]]: ...
