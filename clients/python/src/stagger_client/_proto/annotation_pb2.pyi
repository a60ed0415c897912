from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class DemonstrationMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DEMONSTRATION_MODE_FULL: _ClassVar[DemonstrationMode]
    DEMONSTRATION_MODE_ONE_STATE_PER_EPISODE: _ClassVar[DemonstrationMode]
    DEMONSTRATION_MODE_SUBSAMPLED: _ClassVar[DemonstrationMode]
DEMONSTRATION_MODE_FULL: DemonstrationMode
DEMONSTRATION_MODE_ONE_STATE_PER_EPISODE: DemonstrationMode
DEMONSTRATION_MODE_SUBSAMPLED: DemonstrationMode

class Space(_message.Message):
    __slots__ = ("discrete", "box")
    DISCRETE_FIELD_NUMBER: _ClassVar[int]
    BOX_FIELD_NUMBER: _ClassVar[int]
    discrete: DiscreteSpace
    box: BoxSpace
    def __init__(self, discrete: _Optional[_Union[DiscreteSpace, _Mapping]] = ..., box: _Optional[_Union[BoxSpace, _Mapping]] = ...) -> None: ...

class DiscreteSpace(_message.Message):
    __slots__ = ("n",)
    N_FIELD_NUMBER: _ClassVar[int]
    n: int
    def __init__(self, n: _Optional[int] = ...) -> None: ...

class BoxSpace(_message.Message):
    __slots__ = ("low", "high")
    LOW_FIELD_NUMBER: _ClassVar[int]
    HIGH_FIELD_NUMBER: _ClassVar[int]
    low: _containers.RepeatedScalarFieldContainer[float]
    high: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, low: _Optional[_Iterable[float]] = ..., high: _Optional[_Iterable[float]] = ...) -> None: ...

class State(_message.Message):
    __slots__ = ("values",)
    VALUES_FIELD_NUMBER: _ClassVar[int]
    values: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, values: _Optional[_Iterable[float]] = ...) -> None: ...

class Action(_message.Message):
    __slots__ = ("discrete", "continuous")
    DISCRETE_FIELD_NUMBER: _ClassVar[int]
    CONTINUOUS_FIELD_NUMBER: _ClassVar[int]
    discrete: int
    continuous: ContinuousAction
    def __init__(self, discrete: _Optional[int] = ..., continuous: _Optional[_Union[ContinuousAction, _Mapping]] = ...) -> None: ...

class ContinuousAction(_message.Message):
    __slots__ = ("values",)
    VALUES_FIELD_NUMBER: _ClassVar[int]
    values: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, values: _Optional[_Iterable[float]] = ...) -> None: ...

class Prices(_message.Message):
    __slots__ = ("offline", "interactive")
    OFFLINE_FIELD_NUMBER: _ClassVar[int]
    INTERACTIVE_FIELD_NUMBER: _ClassVar[int]
    offline: int
    interactive: int
    def __init__(self, offline: _Optional[int] = ..., interactive: _Optional[int] = ...) -> None: ...

class ListCatalogRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Catalog(_message.Message):
    __slots__ = ("experts", "environments")
    EXPERTS_FIELD_NUMBER: _ClassVar[int]
    ENVIRONMENTS_FIELD_NUMBER: _ClassVar[int]
    experts: _containers.RepeatedCompositeFieldContainer[ExpertInfo]
    environments: _containers.RepeatedCompositeFieldContainer[EnvironmentInfo]
    def __init__(self, experts: _Optional[_Iterable[_Union[ExpertInfo, _Mapping]]] = ..., environments: _Optional[_Iterable[_Union[EnvironmentInfo, _Mapping]]] = ...) -> None: ...

class ExpertInfo(_message.Message):
    __slots__ = ("name", "environment", "description", "observation_space", "action_space", "default_prices", "reference_return")
    NAME_FIELD_NUMBER: _ClassVar[int]
    ENVIRONMENT_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_SPACE_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_PRICES_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_RETURN_FIELD_NUMBER: _ClassVar[int]
    name: str
    environment: str
    description: str
    observation_space: Space
    action_space: Space
    default_prices: Prices
    reference_return: float
    def __init__(self, name: _Optional[str] = ..., environment: _Optional[str] = ..., description: _Optional[str] = ..., observation_space: _Optional[_Union[Space, _Mapping]] = ..., action_space: _Optional[_Union[Space, _Mapping]] = ..., default_prices: _Optional[_Union[Prices, _Mapping]] = ..., reference_return: _Optional[float] = ...) -> None: ...

class EnvironmentInfo(_message.Message):
    __slots__ = ("name", "description", "observation_space", "action_space", "horizon")
    NAME_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_SPACE_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    name: str
    description: str
    observation_space: Space
    action_space: Space
    horizon: int
    def __init__(self, name: _Optional[str] = ..., description: _Optional[str] = ..., observation_space: _Optional[_Union[Space, _Mapping]] = ..., action_space: _Optional[_Union[Space, _Mapping]] = ..., horizon: _Optional[int] = ...) -> None: ...

class OpenRunRequest(_message.Message):
    __slots__ = ("expert", "environment", "budget_cap", "label")
    EXPERT_FIELD_NUMBER: _ClassVar[int]
    ENVIRONMENT_FIELD_NUMBER: _ClassVar[int]
    BUDGET_CAP_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    expert: str
    environment: str
    budget_cap: int
    label: str
    def __init__(self, expert: _Optional[str] = ..., environment: _Optional[str] = ..., budget_cap: _Optional[int] = ..., label: _Optional[str] = ...) -> None: ...

class GetRunRequest(_message.Message):
    __slots__ = ("run_id",)
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    def __init__(self, run_id: _Optional[str] = ...) -> None: ...

class CloseRunRequest(_message.Message):
    __slots__ = ("run_id",)
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    def __init__(self, run_id: _Optional[str] = ...) -> None: ...

class Run(_message.Message):
    __slots__ = ("run_id", "account_id", "expert", "environment", "prices", "budget_cap", "closed", "label", "created_at_ms", "usage")
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    ACCOUNT_ID_FIELD_NUMBER: _ClassVar[int]
    EXPERT_FIELD_NUMBER: _ClassVar[int]
    ENVIRONMENT_FIELD_NUMBER: _ClassVar[int]
    PRICES_FIELD_NUMBER: _ClassVar[int]
    BUDGET_CAP_FIELD_NUMBER: _ClassVar[int]
    CLOSED_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_MS_FIELD_NUMBER: _ClassVar[int]
    USAGE_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    account_id: str
    expert: str
    environment: str
    prices: Prices
    budget_cap: int
    closed: bool
    label: str
    created_at_ms: int
    usage: Usage
    def __init__(self, run_id: _Optional[str] = ..., account_id: _Optional[str] = ..., expert: _Optional[str] = ..., environment: _Optional[str] = ..., prices: _Optional[_Union[Prices, _Mapping]] = ..., budget_cap: _Optional[int] = ..., closed: _Optional[bool] = ..., label: _Optional[str] = ..., created_at_ms: _Optional[int] = ..., usage: _Optional[_Union[Usage, _Mapping]] = ...) -> None: ...

class DemonstrateRequest(_message.Message):
    __slots__ = ("run_id", "idempotency_key", "episodes", "seed", "mode", "every")
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    IDEMPOTENCY_KEY_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    EVERY_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    idempotency_key: str
    episodes: int
    seed: int
    mode: DemonstrationMode
    every: int
    def __init__(self, run_id: _Optional[str] = ..., idempotency_key: _Optional[str] = ..., episodes: _Optional[int] = ..., seed: _Optional[int] = ..., mode: _Optional[_Union[DemonstrationMode, str]] = ..., every: _Optional[int] = ...) -> None: ...

class DemoStep(_message.Message):
    __slots__ = ("t", "state", "action", "reward", "terminated", "truncated")
    T_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    t: int
    state: State
    action: Action
    reward: float
    terminated: bool
    truncated: bool
    def __init__(self, t: _Optional[int] = ..., state: _Optional[_Union[State, _Mapping]] = ..., action: _Optional[_Union[Action, _Mapping]] = ..., reward: _Optional[float] = ..., terminated: _Optional[bool] = ..., truncated: _Optional[bool] = ...) -> None: ...

class Trajectory(_message.Message):
    __slots__ = ("episode", "env_seed", "steps", "episode_return", "episode_length", "charged", "replayed")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    ENV_SEED_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    EPISODE_RETURN_FIELD_NUMBER: _ClassVar[int]
    EPISODE_LENGTH_FIELD_NUMBER: _ClassVar[int]
    CHARGED_FIELD_NUMBER: _ClassVar[int]
    REPLAYED_FIELD_NUMBER: _ClassVar[int]
    episode: int
    env_seed: int
    steps: _containers.RepeatedCompositeFieldContainer[DemoStep]
    episode_return: float
    episode_length: int
    charged: int
    replayed: bool
    def __init__(self, episode: _Optional[int] = ..., env_seed: _Optional[int] = ..., steps: _Optional[_Iterable[_Union[DemoStep, _Mapping]]] = ..., episode_return: _Optional[float] = ..., episode_length: _Optional[int] = ..., charged: _Optional[int] = ..., replayed: _Optional[bool] = ...) -> None: ...

class AnnotateRequest(_message.Message):
    __slots__ = ("run_id", "idempotency_key", "states")
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    IDEMPOTENCY_KEY_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    idempotency_key: str
    states: _containers.RepeatedCompositeFieldContainer[State]
    def __init__(self, run_id: _Optional[str] = ..., idempotency_key: _Optional[str] = ..., states: _Optional[_Iterable[_Union[State, _Mapping]]] = ...) -> None: ...

class AnnotateResponse(_message.Message):
    __slots__ = ("idempotency_key", "actions", "charged", "replayed")
    IDEMPOTENCY_KEY_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    CHARGED_FIELD_NUMBER: _ClassVar[int]
    REPLAYED_FIELD_NUMBER: _ClassVar[int]
    idempotency_key: str
    actions: _containers.RepeatedCompositeFieldContainer[Action]
    charged: int
    replayed: bool
    def __init__(self, idempotency_key: _Optional[str] = ..., actions: _Optional[_Iterable[_Union[Action, _Mapping]]] = ..., charged: _Optional[int] = ..., replayed: _Optional[bool] = ...) -> None: ...

class GetUsageRequest(_message.Message):
    __slots__ = ("run_id",)
    RUN_ID_FIELD_NUMBER: _ClassVar[int]
    run_id: str
    def __init__(self, run_id: _Optional[str] = ...) -> None: ...

class Usage(_message.Message):
    __slots__ = ("budget", "spent", "remaining", "offline_count", "interactive_count", "offline_cost", "interactive_cost")
    BUDGET_FIELD_NUMBER: _ClassVar[int]
    SPENT_FIELD_NUMBER: _ClassVar[int]
    REMAINING_FIELD_NUMBER: _ClassVar[int]
    OFFLINE_COUNT_FIELD_NUMBER: _ClassVar[int]
    INTERACTIVE_COUNT_FIELD_NUMBER: _ClassVar[int]
    OFFLINE_COST_FIELD_NUMBER: _ClassVar[int]
    INTERACTIVE_COST_FIELD_NUMBER: _ClassVar[int]
    budget: int
    spent: int
    remaining: int
    offline_count: int
    interactive_count: int
    offline_cost: int
    interactive_cost: int
    def __init__(self, budget: _Optional[int] = ..., spent: _Optional[int] = ..., remaining: _Optional[int] = ..., offline_count: _Optional[int] = ..., interactive_count: _Optional[int] = ..., offline_cost: _Optional[int] = ..., interactive_cost: _Optional[int] = ...) -> None: ...

class CreateAccountRequest(_message.Message):
    __slots__ = ("name", "budget", "offline_price", "interactive_price")
    NAME_FIELD_NUMBER: _ClassVar[int]
    BUDGET_FIELD_NUMBER: _ClassVar[int]
    OFFLINE_PRICE_FIELD_NUMBER: _ClassVar[int]
    INTERACTIVE_PRICE_FIELD_NUMBER: _ClassVar[int]
    name: str
    budget: int
    offline_price: int
    interactive_price: int
    def __init__(self, name: _Optional[str] = ..., budget: _Optional[int] = ..., offline_price: _Optional[int] = ..., interactive_price: _Optional[int] = ...) -> None: ...

class CreateAccountResponse(_message.Message):
    __slots__ = ("account", "api_key", "key_id")
    ACCOUNT_FIELD_NUMBER: _ClassVar[int]
    API_KEY_FIELD_NUMBER: _ClassVar[int]
    KEY_ID_FIELD_NUMBER: _ClassVar[int]
    account: Account
    api_key: str
    key_id: str
    def __init__(self, account: _Optional[_Union[Account, _Mapping]] = ..., api_key: _Optional[str] = ..., key_id: _Optional[str] = ...) -> None: ...

class TopUpRequest(_message.Message):
    __slots__ = ("account_id", "amount", "idempotency_key")
    ACCOUNT_ID_FIELD_NUMBER: _ClassVar[int]
    AMOUNT_FIELD_NUMBER: _ClassVar[int]
    IDEMPOTENCY_KEY_FIELD_NUMBER: _ClassVar[int]
    account_id: str
    amount: int
    idempotency_key: str
    def __init__(self, account_id: _Optional[str] = ..., amount: _Optional[int] = ..., idempotency_key: _Optional[str] = ...) -> None: ...

class Account(_message.Message):
    __slots__ = ("account_id", "name", "budget", "spent", "offline_price", "interactive_price", "created_at_ms")
    ACCOUNT_ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    BUDGET_FIELD_NUMBER: _ClassVar[int]
    SPENT_FIELD_NUMBER: _ClassVar[int]
    OFFLINE_PRICE_FIELD_NUMBER: _ClassVar[int]
    INTERACTIVE_PRICE_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_MS_FIELD_NUMBER: _ClassVar[int]
    account_id: str
    name: str
    budget: int
    spent: int
    offline_price: int
    interactive_price: int
    created_at_ms: int
    def __init__(self, account_id: _Optional[str] = ..., name: _Optional[str] = ..., budget: _Optional[int] = ..., spent: _Optional[int] = ..., offline_price: _Optional[int] = ..., interactive_price: _Optional[int] = ..., created_at_ms: _Optional[int] = ...) -> None: ...

class ListAccountsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListAccountsResponse(_message.Message):
    __slots__ = ("accounts",)
    ACCOUNTS_FIELD_NUMBER: _ClassVar[int]
    accounts: _containers.RepeatedCompositeFieldContainer[Account]
    def __init__(self, accounts: _Optional[_Iterable[_Union[Account, _Mapping]]] = ...) -> None: ...

class ApiKey(_message.Message):
    __slots__ = ("key_id", "account_id", "label", "created_at_ms", "revoked_at_ms")
    KEY_ID_FIELD_NUMBER: _ClassVar[int]
    ACCOUNT_ID_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_MS_FIELD_NUMBER: _ClassVar[int]
    REVOKED_AT_MS_FIELD_NUMBER: _ClassVar[int]
    key_id: str
    account_id: str
    label: str
    created_at_ms: int
    revoked_at_ms: int
    def __init__(self, key_id: _Optional[str] = ..., account_id: _Optional[str] = ..., label: _Optional[str] = ..., created_at_ms: _Optional[int] = ..., revoked_at_ms: _Optional[int] = ...) -> None: ...

class CreateApiKeyRequest(_message.Message):
    __slots__ = ("account_id", "label")
    ACCOUNT_ID_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    account_id: str
    label: str
    def __init__(self, account_id: _Optional[str] = ..., label: _Optional[str] = ...) -> None: ...

class CreateApiKeyResponse(_message.Message):
    __slots__ = ("key", "api_key")
    KEY_FIELD_NUMBER: _ClassVar[int]
    API_KEY_FIELD_NUMBER: _ClassVar[int]
    key: ApiKey
    api_key: str
    def __init__(self, key: _Optional[_Union[ApiKey, _Mapping]] = ..., api_key: _Optional[str] = ...) -> None: ...

class ListApiKeysRequest(_message.Message):
    __slots__ = ("account_id",)
    ACCOUNT_ID_FIELD_NUMBER: _ClassVar[int]
    account_id: str
    def __init__(self, account_id: _Optional[str] = ...) -> None: ...

class ListApiKeysResponse(_message.Message):
    __slots__ = ("keys",)
    KEYS_FIELD_NUMBER: _ClassVar[int]
    keys: _containers.RepeatedCompositeFieldContainer[ApiKey]
    def __init__(self, keys: _Optional[_Iterable[_Union[ApiKey, _Mapping]]] = ...) -> None: ...

class RevokeApiKeyRequest(_message.Message):
    __slots__ = ("account_id", "key_id")
    ACCOUNT_ID_FIELD_NUMBER: _ClassVar[int]
    KEY_ID_FIELD_NUMBER: _ClassVar[int]
    account_id: str
    key_id: str
    def __init__(self, account_id: _Optional[str] = ..., key_id: _Optional[str] = ...) -> None: ...

class RotateApiKeyRequest(_message.Message):
    __slots__ = ("account_id", "key_id")
    ACCOUNT_ID_FIELD_NUMBER: _ClassVar[int]
    KEY_ID_FIELD_NUMBER: _ClassVar[int]
    account_id: str
    key_id: str
    def __init__(self, account_id: _Optional[str] = ..., key_id: _Optional[str] = ...) -> None: ...

class RotateApiKeyResponse(_message.Message):
    __slots__ = ("key", "api_key", "revoked")
    KEY_FIELD_NUMBER: _ClassVar[int]
    API_KEY_FIELD_NUMBER: _ClassVar[int]
    REVOKED_FIELD_NUMBER: _ClassVar[int]
    key: ApiKey
    api_key: str
    revoked: ApiKey
    def __init__(self, key: _Optional[_Union[ApiKey, _Mapping]] = ..., api_key: _Optional[str] = ..., revoked: _Optional[_Union[ApiKey, _Mapping]] = ...) -> None: ...
