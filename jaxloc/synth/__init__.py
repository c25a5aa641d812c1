"""Synthetic rainy city: procedural city, drive planner, JAX stereo ray caster, route export,
sequence writer and the training clip sampler."""

from jaxloc.synth._city import Boxes as Boxes, City as City, build_city as build_city
from jaxloc.synth._config import (
    CameraConfig as CameraConfig,
    CityConfig as CityConfig,
    DriveConfig as DriveConfig,
    GeoConfig as GeoConfig,
    SynthConfig as SynthConfig,
    TrafficConfig as TrafficConfig,
)
from jaxloc.synth._drive import Drive as Drive, plan_drive as plan_drive
from jaxloc.synth._render import (
    DynamicBoxes as DynamicBoxes,
    Lighting as Lighting,
    Scene as Scene,
    StereoFrames as StereoFrames,
    render_stereo as render_stereo,
)
from jaxloc.synth._bank import BANK_KINDS as BANK_KINDS, BankPair as BankPair, BankWindow as BankWindow, ClipBank as ClipBank, render_bank as render_bank, write_clip as write_clip
from jaxloc.synth._sampler import Clip as Clip, ClipSampler as ClipSampler, SamplerConfig as SamplerConfig, gt_flow as gt_flow
from jaxloc.synth._still import StillPair as StillPair, sample_motion as sample_motion, still_pair as still_pair
from jaxloc.synth._traffic import MAX_VEHICLES as MAX_VEHICLES, Traffic as Traffic, plan_traffic as plan_traffic
from jaxloc.synth._route import (
    lonlat_to_map as lonlat_to_map,
    map_projection as map_projection,
    map_to_lonlat as map_to_lonlat,
    route_centreline as route_centreline,
    write_route_geojson as write_route_geojson,
    write_route_gpx as write_route_gpx,
)
from jaxloc.synth._osm import cross_track_m as cross_track_m, routed_route as routed_route, write_city_osm as write_city_osm
from jaxloc.synth._sequence import (
    follow_distance_m as follow_distance_m,
    SynthDrive as SynthDrive,
    lighting_for_seed as lighting_for_seed,
    prepare_drive as prepare_drive,
    render_batches as render_batches,
    rig_from_config as rig_from_config,
    write_synth_sequence as write_synth_sequence,
)
from jaxloc.synth._weather import apply_weather as apply_weather, preset_config as preset_config, preset_names as preset_names
