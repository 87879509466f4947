"""pccjax: model-based control of constrained PCC soft robots in JAX.

Implements Della Santina, Bicchi and Rus (2019), "Dynamic control of soft robots
with internal constraints in the presence of obstacles", as pure, jitted, batched
and differentiable functions.
"""

from pccjax._src.common.status import Status as Status
from pccjax._src.common.box import Box as Box
from pccjax._src.model.robot import Robot as Robot
from pccjax._src.model.robot import make_robot as make_robot
from pccjax._src.model.robot import paper_robot as paper_robot
from pccjax._src.model.kinematics import backbone as backbone
from pccjax._src.model.kinematics import check_points as check_points
from pccjax._src.model.kinematics import forward_kinematics as forward_kinematics
from pccjax._src.model.kinematics import from_curvature as from_curvature
from pccjax._src.model.kinematics import segment_transform as segment_transform
from pccjax._src.model.kinematics import tip_position as tip_position
from pccjax._src.model.kinematics import to_curvature as to_curvature
from pccjax._src.actuation.chambers import actuation_matrix as actuation_matrix
from pccjax._src.actuation.chambers import alpha as alpha
from pccjax._src.actuation.chambers import alpha_inv as alpha_inv
from pccjax._src.actuation.chambers import chamber_matrix as chamber_matrix
from pccjax._src.actuation.chambers import steady_state_wrench as steady_state_wrench
from pccjax._src.actuation.allocation import PAPER_LAYOUT_ANGLES
from pccjax._src.actuation.allocation import admissible_margin
from pccjax._src.actuation.allocation import allocate
from pccjax._src.actuation.layout import allocate_layout as allocate_layout
from pccjax._src.actuation.allocation import allocate_segment
from pccjax._src.actuation.layout import chamber_matrix_from_layout as chamber_matrix_from_layout
from pccjax._src.actuation.allocation import force_bounds
from pccjax._src.actuation.allocation import required_force
from pccjax._src.actuation.allocation import segment_margin
from pccjax._src.common.batching import batched as batched
from pccjax._src.common.batching import compiler_options as compiler_options
from pccjax._src.model.dynamics import coriolis_matrix as coriolis_matrix
from pccjax._src.model.dynamics import damping_matrix as damping_matrix
from pccjax._src.model.dynamics import energy as energy
from pccjax._src.model.dynamics import forward_dynamics as forward_dynamics
from pccjax._src.model.dynamics import gravity_vector as gravity_vector
from pccjax._src.model.dynamics import mass_matrix as mass_matrix
from pccjax._src.model.dynamics import stiffness_matrix as stiffness_matrix
from pccjax._src.control.controller import ConstantForces as ConstantForces
from pccjax._src.control.controller import ControlInfo as ControlInfo
from pccjax._src.control.controller import Gains as Gains
from pccjax._src.control.controller import PDController as PDController
from pccjax._src.control.controller import Reference as Reference
from pccjax._src.control.controller import State as State
from pccjax._src.control.controller import control_forces as control_forces
from pccjax._src.control.controller import default_gains as default_gains
from pccjax._src.control.controller import pd_compensation as pd_compensation
from pccjax._src.control.controller import reference_from_paper as reference_from_paper
from pccjax._src.control.controller import state_from_paper as state_from_paper
from pccjax._src.control.simulation import Trajectory
from pccjax._src.actuation.tendon_allocation import allocate_actuators as allocate_actuators
from pccjax._src.control.stepping import applied_forces as applied_forces
from pccjax._src.control.stepping import closed_loop_step as closed_loop_step
from pccjax._src.control.stepping import plant_derivative as plant_derivative
from pccjax._src.control.stepping import rk4_step as rk4_step
from pccjax._src.control.simulation import simulate
from pccjax._src.control.simulation import trajectory_reference
from pccjax._src.feasibility.scenario import Scenario
from pccjax._src.feasibility.scenario_file import load_scenario as load_scenario
from pccjax._src.feasibility.scenario import make_scenario
from pccjax._src.feasibility.scenario import CLEARANCE_MODES
from pccjax._src.feasibility.scenario import SINGULAR_FORCE
from pccjax._src.actuation.chambers import SINGULAR_MARGIN as SINGULAR_MARGIN
from pccjax._src.feasibility.margins import Margins as Margins
from pccjax._src.feasibility.margins import box_signed_distance as box_signed_distance
from pccjax._src.feasibility.margins import config_margins as config_margins
from pccjax._src.feasibility.margins import is_feasible as is_feasible
from pccjax._src.feasibility.margins import min_margin as min_margin
from pccjax._src.feasibility.margins import targets_reached as targets_reached
from pccjax._src.feasibility.inclusion import Inclusion as Inclusion
from pccjax._src.feasibility.inclusion import check_inclusion as check_inclusion
from pccjax._src.feasibility.find_box import BoxResult as BoxResult
from pccjax._src.feasibility.find_box import FindBoxOptions as FindBoxOptions
from pccjax._src.feasibility.find_box import find_feasible_box as find_feasible_box
from pccjax._src.feasibility.find_box import trial_box as trial_box
from pccjax._src.feasibility.sampling import aligned_points as aligned_points
from pccjax._src.feasibility.sampling import box_points as box_points
from pccjax._src.feasibility.certify import Certificate as Certificate
from pccjax._src.feasibility.certify import CertifyOptions as CertifyOptions
from pccjax._src.feasibility.certify import certify_box as certify_box
from pccjax._src.feasibility.certify import singular_inside as singular_inside
from pccjax._src.feasibility.budget import Budget as Budget
from pccjax._src.feasibility.grow import GrowResult
from pccjax._src.feasibility.grow_options import GrowOptions as GrowOptions
from pccjax._src.feasibility.cuts import cut_violations as cut_violations
from pccjax._src.feasibility.grow import grow_box
from pccjax._src.planning.workspace import tip_workspace as tip_workspace
from pccjax._src.planning.workspace import voxel_volume as voxel_volume
from pccjax._src.planning.ik import IK_NONFINITE
from pccjax._src.planning.ik import IK_NOT_REACHED
from pccjax._src.planning.ik import IK_REACHED
from pccjax._src.planning.ik import IKOptions
from pccjax._src.planning.ik import IKResult
from pccjax._src.planning.trajectories import WaypointPath as WaypointPath
from pccjax._src.planning.ik import constrained_ik
from pccjax._src.planning.ik import ik_status_message
from pccjax._src.planning.trajectories import linear_trajectory as linear_trajectory
from pccjax._src.planning.ik import plan_waypoints
from pccjax._src.planning.trajectories import quintic_trajectory as quintic_trajectory
from pccjax._src.planning.trajectories import waypoint_trajectory as waypoint_trajectory

from pccjax._src.model.tendon_routes import Tendons as Tendons
from pccjax._src.model.tendon_routes import make_tendons as make_tendons
from pccjax._src.model.robot_file import load_robot as load_robot
from pccjax._src.model.robot_file import save_robot as save_robot
from pccjax._src.model.kinematics import body_points as body_points
from pccjax._src.actuation.tendons import tendon_forces as tendon_forces
from pccjax._src.actuation.tendons import tendon_jacobian as tendon_jacobian
from pccjax._src.actuation.tendons import tendon_lengths as tendon_lengths
from pccjax._src.control.equilibrium import Equilibrium as Equilibrium
from pccjax._src.control.equilibrium import EquilibriumOptions as EquilibriumOptions
from pccjax._src.control.equilibrium import actuator_forces as actuator_forces
from pccjax._src.control.equilibrium import actuator_vector as actuator_vector
from pccjax._src.control.equilibrium import static_equilibrium as static_equilibrium

from pccjax._src.verification.verify import Verification as Verification
from pccjax._src.verification.verify import VerifyOptions as VerifyOptions
from pccjax._src.verification.verify import verify_box as verify_box

from pccjax import identification as identification  # noqa: E402

__version__ = "0.3.0"

__all__ = [
    "Box",
    "BoxResult",
    "Budget",
    "CLEARANCE_MODES",
    "Certificate",
    "CertifyOptions",
    "ConstantForces",
    "ControlInfo",
    "Equilibrium",
    "EquilibriumOptions",
    "FindBoxOptions",
    "Gains",
    "GrowOptions",
    "GrowResult",
    "IKOptions",
    "IKResult",
    "IK_NONFINITE",
    "IK_NOT_REACHED",
    "IK_REACHED",
    "Inclusion",
    "Margins",
    "PAPER_LAYOUT_ANGLES",
    "PDController",
    "Reference",
    "Robot",
    "SINGULAR_FORCE",
    "SINGULAR_MARGIN",
    "Scenario",
    "State",
    "Status",
    "Tendons",
    "Trajectory",
    "Verification",
    "VerifyOptions",
    "WaypointPath",
    "actuation_matrix",
    "actuator_forces",
    "actuator_vector",
    "admissible_margin",
    "aligned_points",
    "allocate",
    "allocate_layout",
    "allocate_segment",
    "alpha",
    "alpha_inv",
    "allocate_actuators",
    "applied_forces",
    "backbone",
    "batched",
    "body_points",
    "box_points",
    "box_signed_distance",
    "certify_box",
    "chamber_matrix",
    "chamber_matrix_from_layout",
    "check_inclusion",
    "check_points",
    "closed_loop_step",
    "compiler_options",
    "config_margins",
    "constrained_ik",
    "control_forces",
    "coriolis_matrix",
    "cut_violations",
    "damping_matrix",
    "default_gains",
    "energy",
    "find_feasible_box",
    "force_bounds",
    "forward_dynamics",
    "forward_kinematics",
    "from_curvature",
    "gravity_vector",
    "grow_box",
    "identification",
    "ik_status_message",
    "is_feasible",
    "linear_trajectory",
    "load_robot",
    "load_scenario",
    "make_robot",
    "make_scenario",
    "make_tendons",
    "mass_matrix",
    "min_margin",
    "paper_robot",
    "pd_compensation",
    "plan_waypoints",
    "plant_derivative",
    "quintic_trajectory",
    "reference_from_paper",
    "required_force",
    "rk4_step",
    "save_robot",
    "segment_margin",
    "segment_transform",
    "simulate",
    "singular_inside",
    "state_from_paper",
    "static_equilibrium",
    "steady_state_wrench",
    "stiffness_matrix",
    "targets_reached",
    "tendon_forces",
    "tendon_jacobian",
    "tendon_lengths",
    "tip_position",
    "tip_workspace",
    "to_curvature",
    "trajectory_reference",
    "trial_box",
    "verify_box",
    "voxel_volume",
    "waypoint_trajectory",
]
