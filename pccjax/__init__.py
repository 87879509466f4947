"""pccjax: model-based control of constrained PCC soft robots in JAX.

Implements Della Santina, Bicchi and Rus (2019), "Dynamic control of soft robots
with internal constraints in the presence of obstacles", as pure, jitted, batched
and differentiable functions.
"""

from ._status import Status as Status
from ._box import Box as Box
from ._robot import Robot as Robot
from ._robot import make_robot as make_robot
from ._robot import paper_robot as paper_robot
from ._kinematics import backbone as backbone
from ._kinematics import check_points as check_points
from ._kinematics import forward_kinematics as forward_kinematics
from ._kinematics import from_curvature as from_curvature
from ._kinematics import segment_transform as segment_transform
from ._kinematics import tip_position as tip_position
from ._kinematics import to_curvature as to_curvature
from ._actuation import actuation_matrix as actuation_matrix
from ._actuation import alpha as alpha
from ._actuation import alpha_inv as alpha_inv
from ._actuation import chamber_matrix as chamber_matrix
from ._actuation import steady_state_wrench as steady_state_wrench
from ._allocation import PAPER_LAYOUT_ANGLES as PAPER_LAYOUT_ANGLES
from ._allocation import admissible_margin as admissible_margin
from ._allocation import allocate as allocate
from ._allocation import allocate_layout as allocate_layout
from ._allocation import allocate_segment as allocate_segment
from ._allocation import chamber_matrix_from_layout as chamber_matrix_from_layout
from ._allocation import force_bounds as force_bounds
from ._allocation import required_force as required_force
from ._allocation import segment_margin as segment_margin
from ._batching import batched as batched
from ._batching import compiler_options as compiler_options
from ._dynamics import coriolis_matrix as coriolis_matrix
from ._dynamics import damping_matrix as damping_matrix
from ._dynamics import energy as energy
from ._dynamics import forward_dynamics as forward_dynamics
from ._dynamics import gravity_vector as gravity_vector
from ._dynamics import mass_matrix as mass_matrix
from ._dynamics import stiffness_matrix as stiffness_matrix
from ._control import ConstantForces as ConstantForces
from ._control import ControlInfo as ControlInfo
from ._control import Gains as Gains
from ._control import PDController as PDController
from ._control import Reference as Reference
from ._control import State as State
from ._control import control_forces as control_forces
from ._control import default_gains as default_gains
from ._control import pd_compensation as pd_compensation
from ._control import reference_from_paper as reference_from_paper
from ._control import state_from_paper as state_from_paper
from ._simulation import Trajectory as Trajectory
from ._simulation import applied_forces as applied_forces
from ._simulation import closed_loop_step as closed_loop_step
from ._simulation import plant_derivative as plant_derivative
from ._simulation import rk4_step as rk4_step
from ._simulation import simulate as simulate
from ._simulation import trajectory_reference as trajectory_reference
from ._scenario import Scenario as Scenario
from ._scenario import load_scenario as load_scenario
from ._scenario import make_scenario as make_scenario
from ._scenario import CLEARANCE_MODES as CLEARANCE_MODES
from ._scenario import SINGULAR_FORCE as SINGULAR_FORCE
from ._actuation import SINGULAR_MARGIN as SINGULAR_MARGIN
from ._margins import Margins as Margins
from ._margins import box_signed_distance as box_signed_distance
from ._margins import config_margins as config_margins
from ._margins import is_feasible as is_feasible
from ._margins import min_margin as min_margin
from ._margins import targets_reached as targets_reached
from ._inclusion import Inclusion as Inclusion
from ._inclusion import check_inclusion as check_inclusion
from ._find_box import BoxResult as BoxResult
from ._find_box import find_feasible_box as find_feasible_box
from ._find_box import trial_box as trial_box
from ._sampling import aligned_points as aligned_points
from ._sampling import box_points as box_points
from ._certify import Certificate as Certificate
from ._certify import certify_box as certify_box
from ._certify import singular_inside as singular_inside
from ._grow import Budget as Budget
from ._grow import GrowResult as GrowResult
from ._cuts import cut_violations as cut_violations
from ._grow import grow_box as grow_box
from ._workspace import tip_workspace as tip_workspace
from ._workspace import voxel_volume as voxel_volume
from ._planning import IK_NONFINITE as IK_NONFINITE
from ._planning import IK_NOT_REACHED as IK_NOT_REACHED
from ._planning import IK_REACHED as IK_REACHED
from ._planning import IKResult as IKResult
from ._planning import WaypointPath as WaypointPath
from ._planning import constrained_ik as constrained_ik
from ._planning import ik_status_message as ik_status_message
from ._planning import linear_trajectory as linear_trajectory
from ._planning import plan_waypoints as plan_waypoints
from ._planning import quintic_trajectory as quintic_trajectory
from ._planning import waypoint_trajectory as waypoint_trajectory

from . import identification as identification  # noqa: E402

__version__ = "0.1.0"
