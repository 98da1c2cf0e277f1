"""Settings of the API gateway, read from ``SWARMTRACK_API_*`` environment variables.

Built with ``swarmtrack_shared.settings.build_settings(ApiSettings)`` at start-up, never at import.
Nested blocks use ``__``: ``SWARMTRACK_API_WRITER__FLUSH_INTERVAL_S=0.5``,
``SWARMTRACK_API_BUS__CONNECT='["tcp/127.0.0.1:7447"]'``, ``SWARMTRACK_API_RIGS='["rig0"]'``.
"""

from __future__ import annotations

from pathlib import Path
from pydantic import BaseModel, ConfigDict, Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from swarmtrack_shared.bus import BusSettings
from swarmtrack_shared.net import is_loopback
from swarmtrack_shared.schemas import Id

from .classes import DEFAULT_CLASSES, ObjectClassName

#: A rig id as the messages spell it (swarmtrack_shared.schemas.Id: the pattern is written there once).
RigId = Id
#: Largest id or seq a client may ask for: SQLite's INTEGER is 64-bit signed.
INT64_MAX = 2**63 - 1

#: URL schemes of a PostgreSQL history (libpq accepts both).
POSTGRES_SCHEMES = ("postgresql", "postgres")

#: Hard cap of rows in one history page; the ``limit`` query parameter is validated against it.
HISTORY_LIMIT_MAX = 10_000


class WriterSettings(BaseModel):
    """How track states are batched into the history by the writer thread."""

    model_config = ConfigDict(extra="forbid")

    flush_interval_s: float = Field(0.25, gt=0.0, le=60.0, description="longest a state waits in memory")
    flush_rows: int = Field(20_000, ge=1, description="flush as soon as this many rows are pending")
    max_queued_rows: int = Field(500_000, ge=1, description="track states queued for the writer (20 s of 1,000 "
                                 "tracks at 25 Hz); overflow drops the oldest messages, counted as writer.dropped")
    max_backlog_rows: int = Field(250_000, ge=1, description="rows kept while the history cannot be written (a "
                                  "database server down: 5.5 min of 30 tracks at 25 Hz); beyond it the oldest go, "
                                  "counted as writer.overflow_rows")
    retry_max_s: float = Field(5.0, gt=0.0, le=60.0, description="longest wait between writes to a history that "
                               "does not answer")


class PostgresSettings(BaseModel):
    """The history on a PostgreSQL server (``db_url``)."""

    model_config = ConfigDict(extra="forbid")

    partition_s: float = Field(3600.0, ge=60.0, le=30 * 86400.0, description="capture-time span of one partition; "
                               "retention drops whole partitions. Fixed when the history is made")
    pool_size: int = Field(4, ge=1, le=64, description="connections for history reads")
    connect_timeout_s: float = Field(5.0, gt=0.0, le=60.0, description="a read waits this long for a server that "
                                     "does not answer before it fails (503)")


class RetentionSettings(BaseModel):
    """How much history is kept. ``None`` keeps everything.

    Age is measured per rig against the newest capture time stored for that rig, not the wall
    clock: capture times may come from a simulation clock.
    """

    model_config = ConfigDict(extra="forbid")

    max_age_s: float | None = Field(None, gt=0.0)
    max_rows: int | None = Field(None, ge=1)
    interval_s: float = Field(10.0, gt=0.0, description="how often retention runs in the writer thread")


class StreamSettings(BaseModel):
    """WebSocket push of track updates."""

    model_config = ConfigDict(extra="forbid")

    client_queue: int = Field(64, ge=1, description="messages buffered per client; a slow client loses "
                                                    "the oldest (counted as stream.dropped)")
    max_clients: int = Field(64, ge=1)


class PreviewSettings(BaseModel):
    """Camera previews for the dashboard, and the recent frames whose tracks go with them."""

    model_config = ConfigDict(extra="forbid")

    previews_kept: int = Field(4, ge=1, le=100, description="newest previews kept per rig (about 2 s at "
                                                            "one every 0.5 s), so that a client reading the "
                                                            "JSON then the JPEG of one seq gets the same frame")
    tracks_frames: int = Field(200, ge=1, le=10_000, description="TracksMsg kept per rig by seq (8 s at 25 Hz) "
                                                                 "to find the tracks of a preview's frame")


class ServiceHealthSettings(BaseModel):
    """ServiceStats reports of the other services (detector, triangulator, tracker, camera)."""

    model_config = ConfigDict(extra="forbid")

    down_after_s: float = Field(6.0, gt=0.0, description="an instance is down once its last report is older "
                                                         "(3 report intervals of 2 s)")
    forget_after_s: float = Field(600.0, gt=0.0, description="an instance silent this long is dropped, so that "
                                                             "replaced workers do not stay listed for ever")
    gauge_names: list[str] = Field(["tracks.alive", "tracks.confirmed", "detectors"],
                                   description="counters of a report that are levels, not running totals: "
                                               "exported as gauges")

    @model_validator(mode="after")
    def _forget_after_down(self) -> "ServiceHealthSettings":
        if self.forget_after_s < self.down_after_s:
            raise ValueError(f"forget_after_s ({self.forget_after_s}) must be >= down_after_s ({self.down_after_s})")
        return self


class AnalyticsTopicSettings(BaseModel):
    """The swarm figures the API publishes on keys.analytics(rig) (0 s: not published)."""

    model_config = ConfigDict(extra="forbid")

    interval_s: float = Field(1.0, ge=0.0, le=3600.0, description="publish each rig's figures this often")
    separation_m: float = Field(0.5, gt=0.0, le=100.0, description="close-approach alert distance")
    horizon_s: float = Field(2.0, ge=0.0, le=60.0, description="how far ahead approaches are predicted")
    max_alerts: int = Field(100, ge=0, le=10_000)


class ApiSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SWARMTRACK_API_", env_nested_delimiter="__", extra="forbid")

    bus: BusSettings = BusSettings()
    host: str = Field("127.0.0.1", description="bind address; anything off loopback requires api_key")
    port: int = Field(8000, ge=1, le=65535)
    db_path: Path = Field(Path("swarmtrack-history.sqlite3"), description="SQLite history file (when db_url is unset)")
    db_url: SecretStr | None = Field(None, description="postgresql://user:password@host:port/db: the history on a "
                                     "PostgreSQL server, shared by every API replica, instead of db_path")
    postgres: PostgresSettings = Field(default_factory=PostgresSettings)
    analytics: AnalyticsTopicSettings = Field(default_factory=AnalyticsTopicSettings)
    analytics_classes: list[ObjectClassName] = Field(
        list(DEFAULT_CLASSES), min_length=1, description="object classes the swarm figures and close-approach alerts count: "
                                             "the analytics topic's, and GET /api/v1/analytics' without ?class=")
    rigs: list[RigId] | None = Field(None, description="rigs to follow; None follows every rig")
    rig_poses_interval_s: float = Field(5.0, ge=0.0, le=3600.0, description="ask every camera for its rig "
                                        "(pose, field of view: GET /api/v1/rigs) this often; 0: never")
    stale_after_s: float | None = Field(
        5.0, gt=0.0, description="a rig whose last TracksMsg arrived longer ago (receive clock) is left out "
                                 "of the current tracks; None keeps its last tracks forever")
    # Up to the tracker's cache (tracker history_samples, 750 = 30 s at 25 fps): after an outage
    # (the API down, restarting, or cut off) the history gets every TracksMsg of the last that many.
    history_samples: int | None = Field(750, ge=1, description="TracksMsg fetched from the tracker's cache at "
                                        "start and after a gap, so the history has none missing; None: live only")
    writer: WriterSettings = WriterSettings()
    retention: RetentionSettings = RetentionSettings()
    stream: StreamSettings = StreamSettings()
    preview: PreviewSettings = PreviewSettings()
    services: ServiceHealthSettings = ServiceHealthSettings()
    api_key: SecretStr | None = Field(None, min_length=16, description="if set, every endpoint but /health, "
                                      "/live, /ready and the dashboard's static page needs the header X-API-Key "
                                      "(the WebSocket stream also takes it as ?key=)")
    log_level: str = Field("INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR|CRITICAL)$")

    @model_validator(mode="after")
    def _db_url_is_postgresql(self) -> "ApiSettings":
        if self.db_url is not None:
            scheme = self.db_url.get_secret_value().partition("://")[0]
            if scheme not in POSTGRES_SCHEMES:
                raise ValueError(f"db_url (SWARMTRACK_API_DB_URL) must start with postgresql:// or postgres://, "
                                 f"not {scheme + '://' if scheme else 'that'}: only a PostgreSQL server is supported "
                                 "(the SQLite history is db_path)")
        return self

    @model_validator(mode="after")
    def _key_required_off_loopback(self) -> "ApiSettings":
        if not is_loopback(self.host) and self.api_key is None:
            raise ValueError(f"host {self.host!r} is not loopback: set api_key (SWARMTRACK_API_API_KEY) "
                             "so that the tracks are not served to anyone on the network")
        return self
