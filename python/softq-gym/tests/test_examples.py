"""The examples without PyTorch: ``examples/load_agent.py``'s actor must name and shape its
tensors as softq's ``actor.safetensors`` does, or ``load_state_dict(strict=True)`` fails. CI
does not install torch (5 GB), so this reads the example's ``Actor`` from its source (every
``nn.Sequential`` attribute of ``__init__``, the ``nn.Linear`` layers in it by position) and
the agent's tensors from the safetensors header (8-byte length, then JSON).

SOFTQ_AGENT: a ``train`` stage's folder (any agent: the actor's layout is the same for every
task, its sizes come from ``agent.toml``).
"""

import ast
import json
import os
import struct
try:
    import tomllib  # Python >= 3.11
except ImportError:  # pragma: no cover - Python 3.9 and 3.10
    import tomli as tomllib
import unittest

EXAMPLE = os.path.join(
    os.environ.get("SOFTQ_EXAMPLES") or os.path.join(os.path.dirname(__file__), "..", "examples"),
    "load_agent.py",
)


def header_shapes(path):
    """{tensor name: shape} from a safetensors file's header."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
    return {k: v["shape"] for k, v in header.items() if k != "__metadata__"}


def example_shapes(obs_dim, act_dim, body, branch):
    """{tensor name: shape} of the example's Actor(obs_dim, act_dim, body, branch), read from
    its source: ``self.<name> = nn.Sequential(...)`` with ``nn.Linear(in, out)`` at position
    i gives ``<name>.i.weight`` [out, in] and ``<name>.i.bias`` [out]."""
    with open(EXAMPLE) as f:
        tree = ast.parse(f.read())
    actor = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Actor")
    init = next(n for n in actor.body if isinstance(n, ast.FunctionDef) and n.name == "__init__")
    env = {"obs_dim": obs_dim, "act_dim": act_dim, "body": body, "branch": branch}
    shapes = {}
    for stmt in ast.walk(init):
        if not (isinstance(stmt, ast.Assign) and isinstance(stmt.value, ast.Call)):
            continue
        target, call = stmt.targets[0], stmt.value
        if not (isinstance(target, ast.Attribute) and ast.unparse(call.func) == "nn.Sequential"):
            continue
        for i, layer in enumerate(call.args):
            if isinstance(layer, ast.Call) and ast.unparse(layer.func) == "nn.Linear":
                fan_in, fan_out = (eval(ast.unparse(a), {}, env) for a in layer.args[:2])
                shapes[f"{target.attr}.{i}.weight"] = [fan_out, fan_in]
                shapes[f"{target.attr}.{i}.bias"] = [fan_out]
    return shapes


@unittest.skipUnless(os.environ.get("SOFTQ_AGENT"), "SOFTQ_AGENT (a train stage's folder) not set")
class LoadAgentExample(unittest.TestCase):
    def test_the_example_actor_matches_the_saved_tensors(self):
        folder = os.environ["SOFTQ_AGENT"]
        with open(os.path.join(folder, "agent.toml"), "rb") as f:
            agent = tomllib.load(f)
        widths = agent["config"]["widths"]
        expected = example_shapes(
            agent["obs_dim"], agent["act_dim"], widths["actor_body"], widths["actor_branch"]
        )
        saved = header_shapes(os.path.join(folder, "actor.safetensors"))
        self.assertEqual(len(expected), 12, "three Sequentials of two Linear layers each")
        self.assertEqual(expected, saved)


if __name__ == "__main__":
    unittest.main()
