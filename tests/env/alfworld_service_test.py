"""`viper env serve --backend alfworld` against ALFWorld's own engine on the real game files.

Run by ctest with the engine venv's python:
    alfworld_service_test.py VIPER_BINARY GAMES_DIR   (GAMES_DIR holds alfworld-valid_seen.tar.xz)
Checks the service's contract (health, game listing by ALFWorld's rules, auth, every refusal
message) and that what it serves is what the engine itself says: each task type's expert episode
is replayed through a second, in-process engine and must give the same text, admissible commands
and `won` at every step.
"""

import collections
import json
import warnings
import os
import random
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import unittest

import grpc

VIPER, GAMES_DIR = sys.argv[1], sys.argv[2]
warnings.simplefilter("ignore", ResourceWarning)  # textworld leaves game files open
SOURCE_DIR = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(SOURCE_DIR, "env", "alfworld"))
TOKEN = "test-token-3f9a"
VALID_SEEN_PER_TASK = {"pick_and_place_simple": 35, "look_at_obj_in_light": 13,
                       "pick_clean_then_place_in_recep": 27, "pick_heat_then_place_in_recep": 16,
                       "pick_cool_then_place_in_recep": 25, "pick_two_obj_and_place": 24}


class AlfworldServiceTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix="alfworld-service-test-")
        archive = os.path.join(GAMES_DIR, "alfworld-valid_seen.tar.xz")
        if not os.path.isfile(archive):
            raise RuntimeError(f"{archive} is missing: the test needs the real ALFWorld game files")
        with tarfile.open(archive) as t:
            t.extractall(cls.tmp, filter="data")
        cls.data = cls.tmp
        # A broken copy of one game, in a second data folder, for the unreadable-game refusal.
        cls.broken = os.path.join(cls.tmp, "broken")
        split = os.path.join(cls.tmp, "json_2.1.1", "valid_seen")
        first = sorted(os.listdir(split))[0]
        trial = sorted(os.listdir(os.path.join(split, first)))[0]
        dest = os.path.join(cls.broken, "json_2.1.1", "valid_seen", first, trial)
        shutil.copytree(os.path.join(split, first, trial), dest)
        with open(os.path.join(dest, "game.tw-pddl"), "w") as f:
            f.write('{"pddl_domain": "(define')
        with open(os.path.join(cls.tmp, "token"), "w") as f:
            f.write(TOKEN + "\n")
        cls.pb, cls.stub, cls.proc = cls.start_service(cls.data, token_file=os.path.join(cls.tmp, "token"))
        cls.meta = [("authorization", f"Bearer {TOKEN}")]

    @classmethod
    def tearDownClass(cls):
        cls.proc.terminate()
        cls.proc.communicate(timeout=120)
        shutil.rmtree(cls.tmp, ignore_errors=True)

    @classmethod
    def start_service(cls, data, token_file=""):
        port_file = tempfile.mktemp(dir=cls.tmp)
        argv = [VIPER, "env", "serve", "--backend", "alfworld", "--data", data, "--port", "0",
                "--port-file", port_file]
        if token_file:
            argv += ["--auth-token-file", token_file]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.time() + 120
        while not os.path.exists(port_file):
            if proc.poll() is not None:
                raise RuntimeError(f"service exited {proc.returncode}: {proc.stdout.read()}")
            if time.time() > deadline:
                raise RuntimeError("service did not listen within 120 s")
            time.sleep(0.1)
        port = int(open(port_file).read())
        # The stubs the service generated are in a scratch folder; make our own the same way.
        import alfworld_service
        pb, pb_grpc = alfworld_service.load_stubs(os.path.join(SOURCE_DIR, "proto", "env.proto"))
        cls.port = port
        stub = pb_grpc.EnvServiceStub(grpc.insecure_channel(f"127.0.0.1:{port}"))
        return pb, stub, proc

    def options(self, **kw):
        o = dict(episode_cap=50, image_size=300, data_version="2.1.1", seed=0, render=False)
        o.update(kw)
        return self.pb.EnvOptions(**o)

    def reset(self, session, items, stub=None, meta=None):
        return (stub or self.stub).Reset(self.pb.ResetRequest(protocol_version=1, session_id=session, items=items),
                                         metadata=self.meta if meta is None else meta)

    def step(self, session, slot, command):
        return self.stub.Step(self.pb.StepRequest(protocol_version=1, session_id=session,
                                                  items=[self.pb.StepItem(slot=slot, command=command)]),
                              metadata=self.meta).observations[0]

    def assert_refused(self, call, code, *fragments):
        with self.assertRaises(grpc.RpcError) as ctx:
            call()
        self.assertEqual(ctx.exception.code(), code, ctx.exception.details())
        for fragment in fragments:
            self.assertIn(fragment, ctx.exception.details())

    def test_health_and_listing_follow_alfworlds_rules(self):
        health = self.stub.Health(self.pb.HealthRequest(), metadata=self.meta)
        self.assertEqual(health.backend, "alfworld")
        self.assertIn("valid_seen", health.splits)
        games = self.stub.ListGames(self.pb.ListGamesRequest(protocol_version=1, split="valid_seen"),
                                    metadata=self.meta).games
        self.assertEqual(len(games), 140)
        self.assertEqual(dict(collections.Counter(g.task_type for g in games)), VALID_SEEN_PER_TASK)
        self.assertEqual([g.name for g in games], sorted(g.name for g in games))
        self.assertFalse(any("movable" in g.name or "Sliced" in g.name for g in games))

    def test_standard_health_check_answers_as_kubernetes_probes_call_it(self):
        # grpc.health.v1.Health/Check, as the kubelet's gRPC probe and the C++ servers speak it:
        # HealthCheckRequest{service} -> HealthCheckResponse{status}; SERVING is 1 (bytes 08 01).
        check = grpc.insecure_channel(f"127.0.0.1:{self.port}").unary_unary("/grpc.health.v1.Health/Check")
        self.assertEqual(check(b""), b"\x08\x01")
        name = b"viper.env.v1.EnvService"
        self.assertEqual(check(b"\x0a" + bytes([len(name)]) + name), b"\x08\x01")
        with self.assertRaises(grpc.RpcError) as ctx:
            check(b"\x0a\x05other")
        self.assertEqual(ctx.exception.code(), grpc.StatusCode.NOT_FOUND)
        self.assertIn("unknown service 'other'", ctx.exception.details())

    def test_refusals_name_the_problem(self):
        ok = lambda **kw: self.pb.ResetItem(**{**dict(slot=0, split="valid_seen", game_index=0,
                                                     options=self.options()), **kw})
        U, I, F = grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.FAILED_PRECONDITION
        self.assert_refused(lambda: self.reset("r", [ok()], meta=[]), U, "missing 'authorization")
        self.assert_refused(lambda: self.reset("r", [ok()], meta=[("authorization", "Bearer nope")]), U, "invalid bearer token")
        self.assert_refused(lambda: self.reset("r", [ok(split="valid_unseen")]), I, "unknown split 'valid_unseen'", "has: valid_seen")
        self.assert_refused(lambda: self.reset("r", [ok(game_index=140)]), I, "items[0].game_index 140", "0..139")
        self.assert_refused(lambda: self.reset("r", [ok(options=self.options(render=True))]), I, "items[0].options.render")
        self.assert_refused(lambda: self.reset("r", [ok(options=self.options(data_version="2.1.2"))]), I, "data_version '2.1.2'")
        self.assert_refused(lambda: self.reset("r", [ok(options=self.options(episode_cap=0))]), I, "episode_cap must be in 1..1000")
        self.assert_refused(lambda: self.reset("r", [ok(), ok()]), I, "items[1].slot 0 repeats items[0].slot")
        self.assert_refused(lambda: self.reset("bad id", [ok()]), I, "session_id has a non-printable or space")
        self.assert_refused(lambda: self.step("never", 0, "look"), F, "session 'never' is unknown")
        self.reset("r", [ok()])
        self.assert_refused(lambda: self.step("r", 1, "look"), F, "items[0].slot 1 has never been reset")
        self.assert_refused(lambda: self.step("r", 0, "look\n"), I, "control character 0x0a")

    def test_unreadable_game_and_missing_folder(self):
        pb, stub, proc = self.start_service(self.broken)
        try:
            item = pb.ResetItem(slot=0, split="valid_seen", game_index=0, options=self.options())
            self.assert_refused(lambda: self.reset("b", [item], stub=stub, meta=[]),
                                grpc.StatusCode.FAILED_PRECONDITION, "game.tw-pddl is not valid JSON")
        finally:
            proc.terminate()
            proc.communicate(timeout=120)
        missing = subprocess.run([VIPER, "env", "serve", "--backend", "alfworld", "--data",
                                  os.path.join(self.tmp, "nowhere"), "--port", "0"],
                                 capture_output=True, text=True, timeout=120)
        self.assertEqual(missing.returncode, 2)
        self.assertIn("does not exist", missing.stderr)

    def test_served_episodes_are_the_engines_own(self):
        """One expert episode and one seeded random episode per task type, replayed in-process."""
        from engine import AlfworldGame, goal_of
        games = self.stub.ListGames(self.pb.ListGamesRequest(protocol_version=1, split="valid_seen"),
                                    metadata=self.meta).games
        first_of_task = {}
        for index, g in enumerate(games):
            first_of_task.setdefault(g.task_type, (index, g.name))
        rng = random.Random(7)
        wins = 0
        for task_type, (index, name) in sorted(first_of_task.items()):
            for policy in ("expert", "random"):
                obs = self.reset("play", [self.pb.ResetItem(slot=3, split="valid_seen", game_index=index,
                                                            options=self.options(episode_cap=30))]).observations[0]
                self.assertEqual(obs.task_type, task_type)
                self.assertEqual(obs.game_name, name)
                replay = AlfworldGame(os.path.join(self.data, "json_2.1.1", "valid_seen", name, "game.tw-pddl"))
                state = replay.reset()
                self.assertEqual(obs.text, state.text)
                self.assertEqual(obs.goal, goal_of(state.text))
                while not obs.done:
                    self.assertEqual(list(obs.admissible_commands), state.admissible_commands)
                    self.assertEqual(list(obs.admissible_commands), sorted(obs.admissible_commands))
                    command = obs.expert_action if policy == "expert" else rng.choice(list(obs.admissible_commands))
                    if policy == "expert":
                        self.assertIn(command, obs.admissible_commands)
                    obs = self.step("play", 3, command)
                    state = replay.step(command)
                    self.assertEqual(obs.text, state.text, f"{name} after {command!r}")
                    self.assertEqual(obs.won, state.won)
                    self.assertTrue(obs.command_admissible)
                self.assertEqual(obs.reward, 1.0 if obs.won else 0.0)
                self.assertTrue(obs.won or obs.steps == 30)
                self.assertEqual(obs.expert_action, "")
                wins += policy == "expert" and obs.won
        # The real expert wins some episodes (its success is a measured fact, reported by
        # `viper eval --agents expert`); zero would mean expert_action is not the expert's.
        self.assertGreater(wins, 0)


class BothBackendsTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix="alfworld-backends-test-")
        with tarfile.open(os.path.join(GAMES_DIR, "alfworld-valid_seen.tar.xz")) as t:
            t.extractall(cls.tmp, filter="data")

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def test_seeded_random_agent_scores_the_same_on_both_engines(self):
        """`viper eval --agents random` draws from the admissible lists with a fixed seed, so the real
        engine (alfworld backend) and the built-in engine reading the same files must agree."""
        tables = []
        for backend in (["--env-backend", "alfworld"], []):
            out = subprocess.run([VIPER, "eval", "--agents", "random,expert", "--split", "valid_seen", "--max-games", "12",
                                  "--episode-cap", "15", "--env-data", self.tmp, "--json"] + backend,
                                 capture_output=True, text=True, timeout=600)
            self.assertEqual(out.returncode, 0, out.stderr[-2000:])
            tables.append(json.loads(out.stdout))
        self.assertEqual(tables[0]["rows"]["random"], tables[1]["rows"]["random"])
        self.assertEqual(tables[0]["rows"]["random"]["episodes"], 12)

    def test_demonstrations_and_frames_of_real_games(self):
        """The built-in engine's reading of real files writes demonstrations with rendered frames."""
        out = os.path.join(self.tmp, "demos")
        run = subprocess.run([VIPER, "expert", "--split", "valid_seen", "--env-data", self.tmp, "--limit", "3",
                              "--out", out, "--json"], capture_output=True, text=True, timeout=300)
        self.assertEqual(run.returncode, 0, run.stderr[-2000:])
        manifest = json.load(open(os.path.join(out, "manifest.json")))
        self.assertEqual(len(manifest["episodes"]), 3)
        episode = json.load(open(os.path.join(out, manifest["episodes"][0]["dir"], "episode.json")))
        self.assertTrue(episode["goal"] and episode["steps"])
        first = episode["steps"][0]
        self.assertTrue(os.path.getsize(os.path.join(out, manifest["episodes"][0]["dir"], first["frame"])) > 1000)
        self.assertIn("middle of a", first["description"])  # the room overview before the first move
        self.assertIn(first["action"], first["admissible"])


if __name__ == "__main__":
    unittest.main(argv=[sys.argv[0]], verbosity=2)
