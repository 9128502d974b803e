"""EnvService (proto/env.proto) over ALFWorld's own text engine.

The same contract as the built-in server (env/service/env_service.cc): client-chosen sessions of
numbered slots, batched Reset/Step, every field validated with INVALID_ARGUMENT naming it, an
optional bearer token, Health and ListGames. A bad item fails the whole call and changes no slot.
"""

import dataclasses
import hmac
import sys
import threading
import time

import grpc

from engine import ENGINE_LOCK, AlfworldGame, goal_of
from games import GameListError, available_splits, list_split

PROTOCOL_VERSION = 1
MAX_SESSION_ID = 64
MAX_COMMAND_BYTES = 512
DATA_VERSIONS = ("2.1.1", "2.1.3")  # 2.1.3: played as ALFWorld's patch script makes the files
NOTHING_HAPPENS = "Nothing happens."


class RequestError(Exception):
    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


def invalid(message):
    return RequestError(grpc.StatusCode.INVALID_ARGUMENT, message)


@dataclasses.dataclass
class ServiceOptions:
    max_sessions: int = 64
    max_slots_per_session: int = 256
    max_batch_items: int = 64
    session_idle_timeout_s: float = 30 * 60
    auth_token: str = ""


@dataclasses.dataclass
class Slot:
    game: AlfworldGame
    game_name: str
    task_type: str
    episode_cap: int
    goal: str = ""
    steps: int = 0
    done: bool = False
    won: bool = False
    admissible: list = dataclasses.field(default_factory=list)
    expert_action: str = ""


class Session:
    def __init__(self):
        self.lock = threading.Lock()
        self.slots = {}
        self.last_used = time.monotonic()
        self.in_flight = 0


def check_printable_token(value, field):
    for i, ch in enumerate(value):
        if not ("!" <= ch <= "~"):
            raise invalid(f"{field} has a non-printable or space character at byte {i}")


def check_command(command, field):
    raw = command.encode("utf-8")
    if len(raw) > MAX_COMMAND_BYTES:
        raise invalid(f"{field} is {len(raw)} bytes (max {MAX_COMMAND_BYTES})")
    for i, b in enumerate(raw):
        if b < 0x20 or b == 0x7F:
            raise invalid(f"{field} has control character 0x{b:02x} at byte {i}")


class AlfworldEnvService:
    """The servicer; `pb` is the generated env_pb2 module."""

    def __init__(self, pb, data_root, options):
        self.pb = pb
        self.data_root = data_root
        self.options = options
        self._mu = threading.Lock()
        self._sessions = {}
        self._listings = {}  # split -> SplitListing, read once

    # ---- games -------------------------------------------------------------------------------

    def listing(self, split):
        with self._mu:
            cached = self._listings.get(split)
        if cached is not None:
            return cached
        listing = list_split(self.data_root, split)  # GameListError names the split
        print(f"alfworld_service: split {split}: {len(listing.games)} playable games, "
              f"{len(listing.skipped)} trials left out by ALFWorld's rules", file=sys.stderr, flush=True)
        with self._mu:
            self._listings.setdefault(split, listing)
        return listing

    # ---- sessions ----------------------------------------------------------------------------

    def _find_session(self, session_id, create):
        now = time.monotonic()
        with self._mu:
            for sid in [s for s, v in self._sessions.items()
                        if v.in_flight == 0 and now - v.last_used > self.options.session_idle_timeout_s]:
                del self._sessions[sid]
            session = self._sessions.get(session_id)
            if session is None:
                if not create:
                    raise RequestError(grpc.StatusCode.FAILED_PRECONDITION,
                                       f"session '{session_id}' is unknown: Reset creates it")
                if len(self._sessions) >= self.options.max_sessions:
                    raise RequestError(grpc.StatusCode.RESOURCE_EXHAUSTED,
                                       f"the server already holds max_sessions ({self.options.max_sessions}) sessions")
                session = self._sessions[session_id] = Session()
            session.in_flight += 1
            session.last_used = now
            return session

    def _release(self, session):
        with self._mu:
            session.in_flight -= 1
            session.last_used = time.monotonic()

    # ---- checks ------------------------------------------------------------------------------

    def _check_auth(self, context):
        if not self.options.auth_token:
            return
        values = [v for k, v in context.invocation_metadata() if k == "authorization"]
        if not values:
            raise RequestError(grpc.StatusCode.UNAUTHENTICATED, "missing 'authorization: Bearer <token>' metadata")
        if len(values) > 1:
            raise RequestError(grpc.StatusCode.UNAUTHENTICATED, "more than one 'authorization' metadata entry")
        if not values[0].startswith("Bearer "):
            raise RequestError(grpc.StatusCode.UNAUTHENTICATED, "'authorization' metadata must be 'Bearer <token>'")
        if not hmac.compare_digest(values[0][len("Bearer "):].encode(), self.options.auth_token.encode()):
            raise RequestError(grpc.StatusCode.UNAUTHENTICATED, "invalid bearer token")

    def _check_common(self, context, request):
        self._check_auth(context)  # first: an unauthenticated caller learns nothing more
        if request.protocol_version != PROTOCOL_VERSION:
            raise invalid(f"protocol_version {request.protocol_version} is not supported "
                          f"(this server speaks {PROTOCOL_VERSION})")
        sid = request.session_id
        if not sid:
            raise invalid("session_id is empty")
        if len(sid) > MAX_SESSION_ID:
            raise invalid(f"session_id is {len(sid)} characters (max {MAX_SESSION_ID})")
        check_printable_token(sid, "session_id")
        n = len(request.items)
        if n == 0:
            raise invalid("items is empty")
        if n > self.options.max_batch_items:
            raise invalid(f"items has {n} entries (max {self.options.max_batch_items})")

    def _check_slots(self, items):
        seen = {}
        for i, item in enumerate(items):
            if item.slot >= self.options.max_slots_per_session:
                raise invalid(f"items[{i}].slot {item.slot} is out of range "
                              f"(0..{self.options.max_slots_per_session - 1})")
            if item.slot in seen:
                raise invalid(f"items[{i}].slot {item.slot} repeats items[{seen[item.slot]}].slot")
            seen[item.slot] = i

    def _game_of(self, i, item):
        if not item.HasField("options"):
            raise invalid(f"items[{i}].options is missing")
        o = item.options
        if not 1 <= o.episode_cap <= 1000:
            raise invalid(f"items[{i}].options: episode_cap must be in 1..1000, got {o.episode_cap}")
        if not 32 <= o.image_size <= 2048:
            raise invalid(f"items[{i}].options: image_size must be in 32..2048, got {o.image_size}")
        if o.data_version not in DATA_VERSIONS:
            raise invalid(f"items[{i}].options: data_version '{o.data_version}' is not served by the alfworld "
                          "backend (2.1.1: the files as they are; 2.1.3: as ALFWorld's patch script makes them)")
        if o.render:
            raise invalid(f"items[{i}].options.render: the alfworld backend serves text only (THOR's frames are "
                          "not available); set env.render: false")
        try:
            games = self.listing(item.split).games
        except GameListError as e:
            raise invalid(f"items[{i}].split: {e}") from None
        if not 0 <= item.game_index < len(games):
            raise invalid(f"items[{i}].game_index {item.game_index} is out of range for split {item.split} "
                          f"(0..{len(games) - 1})")
        return games[item.game_index], o.episode_cap

    # ---- observations ------------------------------------------------------------------------

    def _observation(self, slot_number, slot, text, reward, command_admissible):
        return self.pb.Observation(
            slot=slot_number, text=text, admissible_commands=slot.admissible, reward=reward,
            done=slot.done, won=slot.won, goal=slot.goal, task_type=slot.task_type,
            game_name=slot.game_name, steps=slot.steps, command_admissible=command_admissible,
            expert_action="" if slot.done else slot.expert_action)

    @staticmethod
    def _apply(slot, state):
        slot.admissible = state.admissible_commands
        slot.won = state.won
        slot.expert_action = state.expert_action

    def _load(self, session, i, item, game_file):
        """The slot's engine for this game: kept when it already holds it (loading parses the whole
        PDDL problem), else loaded. A file the engine cannot read fails the call here, before any
        slot changes."""
        old = session.slots.get(item.slot)
        version = item.options.data_version
        if old is not None and old.game.path == game_file.path and old.game.data_version == version:
            return old.game
        try:
            with ENGINE_LOCK:
                return AlfworldGame(game_file.path, version)
        except GameListError as e:
            raise RequestError(grpc.StatusCode.FAILED_PRECONDITION,
                               f"items[{i}]: game {item.game_index} of {item.split}: {e}") from None

    def _reset_slot(self, session, slot_number, game, game_file, episode_cap):
        with ENGINE_LOCK:
            state = game.reset()
        slot = Slot(game=game, game_name=game_file.name, task_type=game_file.task_type, episode_cap=episode_cap)
        slot.goal = goal_of(state.text)
        self._apply(slot, state)
        slot.done = slot.won
        session.slots[slot_number] = slot
        return self._observation(slot_number, slot, state.text, 0.0, False)

    def _step_slot(self, slot_number, slot, command):
        if slot.done:
            return self._observation(slot_number, slot, NOTHING_HAPPENS, 0.0, False)
        stripped = command.strip()
        admissible = stripped in slot.admissible
        with ENGINE_LOCK:
            state = slot.game.step(stripped)
        slot.steps += 1
        was_won = slot.won
        self._apply(slot, state)
        reward = 1.0 if slot.won and not was_won else 0.0
        slot.done = slot.won or slot.steps >= slot.episode_cap
        return self._observation(slot_number, slot, state.text, reward, admissible)

    # ---- RPCs --------------------------------------------------------------------------------

    def _serve(self, context, body):
        try:
            return body()
        except RequestError as e:
            context.abort(e.code, str(e))
        except GameListError as e:
            context.abort(grpc.StatusCode.FAILED_PRECONDITION, str(e))

    def Reset(self, request, context):
        def body():
            self._check_common(context, request)
            self._check_slots(request.items)
            chosen = [self._game_of(i, item) for i, item in enumerate(request.items)]
            session = self._find_session(request.session_id, create=True)
            try:
                with session.lock:
                    loaded = [self._load(session, i, item, game_file)
                              for i, (item, (game_file, _)) in enumerate(zip(request.items, chosen))]
                    return self.pb.ResetResponse(observations=[
                        self._reset_slot(session, item.slot, game, game_file, cap)
                        for item, game, (game_file, cap) in zip(request.items, loaded, chosen)])
            finally:
                self._release(session)
        return self._serve(context, body)

    def Step(self, request, context):
        def body():
            self._check_common(context, request)
            self._check_slots(request.items)
            for i, item in enumerate(request.items):
                check_command(item.command, f"items[{i}].command")
            session = self._find_session(request.session_id, create=False)
            try:
                with session.lock:
                    for i, item in enumerate(request.items):
                        if item.slot not in session.slots:
                            raise RequestError(grpc.StatusCode.FAILED_PRECONDITION,
                                               f"items[{i}].slot {item.slot} has never been reset")
                    return self.pb.StepResponse(observations=[
                        self._step_slot(item.slot, session.slots[item.slot], item.command)
                        for item in request.items])
            finally:
                self._release(session)
        return self._serve(context, body)

    def Health(self, request, context):
        def body():
            self._check_auth(context)
            with self._mu:
                sessions = len(self._sessions)
            return self.pb.HealthResponse(serving=True, backend="alfworld", protocol_version=PROTOCOL_VERSION,
                                          sessions=sessions, splits=available_splits(self.data_root))
        return self._serve(context, body)

    def ListGames(self, request, context):
        def body():
            self._check_auth(context)
            if request.protocol_version != PROTOCOL_VERSION:
                raise invalid(f"protocol_version {request.protocol_version} is not supported "
                              f"(this server speaks {PROTOCOL_VERSION})")
            try:
                games = self.listing(request.split).games
            except GameListError as e:
                raise invalid(f"split: {e}") from None
            return self.pb.ListGamesResponse(
                games=[self.pb.GameInfo(name=g.name, task_type=g.task_type) for g in games])
        return self._serve(context, body)
