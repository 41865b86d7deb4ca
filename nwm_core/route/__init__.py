"""Teach and repeat: a route is a folder of frames a metre apart (`folder`), followed by localising each view
among its nodes and planning toward the node ahead (`tracker`)."""

from nwm_core.route.folder import Route, RouteCamera, RouteError, load_route, select_nodes
from nwm_core.route.tracker import Localisation, RouteTracker, TrackerConfig, default_tracker, encode_nodes

__all__ = ["Localisation", "Route", "RouteCamera", "RouteError", "RouteTracker", "TrackerConfig", "default_tracker",
           "encode_nodes", "load_route", "select_nodes"]
