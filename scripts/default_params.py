#!/usr/bin/env python3
"""Writes config/default_params.yaml from the defaults in cfg/*.cfg (--check: fail if it differs).

The .cfg files are the single source of the parameters' defaults, ranges and meanings; the YAML is
what localization.launch loads, keyed by nodelet name."""
import os
import sys
import types

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODELETS = [("NodeDetector", "node_detector"), ("CodeReader", "code_reader"), ("PoseEstimator", "pose_estimator")]


class _Recorder:
    """Stands in for dynamic_reconfigure's ParameterGenerator and its groups: records add() calls."""

    def __init__(self, params):
        self.params = params

    def add(self, name, paramtype, level, description, default=None, min=None, max=None, edit_method=""):
        if edit_method:
            description = "%s: %s" % (description, edit_method)
        self.params.append((name, paramtype, description, default, min, max))

    def add_group(self, name, **kwargs):
        self.params.append(("#group", name))
        return self

    def generate(self, *args):
        return 0

    def const(self, name, paramtype, value, description):
        return "%s = %s (%s)" % (value, name, description)

    def enum(self, constants, description):
        return "; ".join(constants)


def read_cfg(path):
    params = []
    fake = types.ModuleType("dynamic_reconfigure.parameter_generator_catkin")
    fake.ParameterGenerator = lambda: _Recorder(params)
    for t in ("int_t", "double_t", "bool_t", "str_t"):
        setattr(fake, t, t[:-2])
    sys.modules["dynamic_reconfigure"] = types.ModuleType("dynamic_reconfigure")
    sys.modules["dynamic_reconfigure.parameter_generator_catkin"] = fake
    code = open(path).read().replace("exit(gen.generate(", "(gen.generate(")
    exec(compile(code, path, "exec"), {"__name__": "cfg"})
    return params


def render():
    lines = ["# Default parameters of the pipeline, keyed by nodelet name: the launch argument params:=FILE",
             "# loads a file of this shape (a site's copy needs only what it changes; the rest keeps these",
             "# defaults). Generated from cfg/*.cfg by scripts/default_params.py: edit the .cfg, then run it.",
             "# Every value is validated at start-up; an out-of-range one stops the nodelet with its name and value.",
             ""]
    for cfg, nodelet in NODELETS:
        lines.append("%s:" % nodelet)
        for p in read_cfg(os.path.join(ROOT, "cfg", cfg + ".cfg")):
            if p[0] == "#group":
                lines.append("  # --- %s" % p[1])
                continue
            name, kind, description, default, lo, hi = p
            value = ("true" if default else "false") if kind == "bool" else repr(default)
            rng = "" if kind == "bool" else " [%s, %s]" % (lo, hi)
            lines.append("  %s: %s  # %s%s" % (name, value, description, rng))
        lines.append("")
    return "\n".join(lines)


def main():
    arguments = sys.argv[1:]
    if arguments and arguments != ["--check"]:
        # Anything else (a typo, --help) must not rewrite the file.
        print("usage: default_params.py [--check]\n  writes config/default_params.yaml from cfg/*.cfg; "
              "--check: exit 1 when it differs")
        return 0 if arguments[0] in ("-h", "--help") else 2
    text = render()
    path = os.path.join(ROOT, "config", "default_params.yaml")
    if "--check" in sys.argv:
        current = open(path).read() if os.path.exists(path) else ""
        if current != text:
            print("config/default_params.yaml is not what cfg/*.cfg give: run scripts/default_params.py")
            return 1
        print("config/default_params.yaml matches cfg/*.cfg")
        return 0
    with open(path, "w") as f:
        f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
