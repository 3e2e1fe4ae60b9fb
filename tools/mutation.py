"""Mutation testing of forcectl, one module group at a time (mutmut 3.x); every module is in one group.

Each group is mutated in a scratch copy of the repository (``.mutation/<group>/``, git-ignored) with
its own fast test selection, so a run never touches the working tree and groups can be run one by
one on a slow machine. The base configuration is ``[tool.mutmut]`` in ``pyproject.toml``; this
script overrides ``only_mutate`` and the test selection per group.

Usage::

    python tools/mutation.py list                 # the groups, their files and tests
    python tools/mutation.py run GROUP [GROUP…]   # mutate and test (slow: minutes to an hour per group)
    python tools/mutation.py run GROUP --again --only 'forcectl.sim.loop.x_simulate__mutmut_1*'
                                                  # re-check chosen mutants after adding tests
    python tools/mutation.py survivors GROUP      # the surviving mutants not listed as equivalent, as diffs
    python tools/mutation.py score                # the report's table: killed / (checked − equivalent)

``pip install -e '.[test,mutation]'`` installs mutmut. The score counts a mutant as killed when a
selected test failed (or timed out) on it; "no tests" (no selected test calls the mutated
function) and "survived" both count against the score. Equivalent mutants are listed with the
reason in ``tests/mutation_equivalent.txt`` (and in prose in ``tests/MUTATION.md``) and removed
from the denominator.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".mutation"

#: group → (files to mutate, relative to src/forcectl; the tests that check them)
P = "tests/test_properties.py::"
M = "tests/test_mujoco.py::test_"
_MUJOCO_TESTS = """
    mass_matrix_and_bias_forces_match_pinocchio parameters_come_from_the_plant_model_not_the_urdf
    contact_point_and_tip_geometry static_push_is_stiff_and_along_the_normal
    contact_loss_and_recontact_are_events plane_set_and_sphere_walls
    cylinder_wall_and_refused_surfaces kelvin_voigt_wall_has_the_stiffness_and_damping_asked
    kelvin_voigt_wall_matches_the_compliant_plant_open_loop
    sliding_with_friction_separates_the_stiff_wall_not_the_kelvin_voigt_wall
    kelvin_voigt_step_too_long_is_a_model_error reference_scenario_on_mujoco_tracks_the_force
    replace_plant_keeps_h_and_friction_settings bad_mujoco_plant_settings_are_scenario_errors
    robot_without_urdf_is_a_model_error missing_mujoco_is_a_dependency_error
""".split()
_WORKPIECE_TESTS = """
    gradient_hessian_and_hessian_vector_against_finite_differences signed_distance_surfaces
    bowl_and_bore_keep_the_robot_inside constraint_jacobian_and_jacobian_dot_against_finite_differences
    custom_surface_errors_name_the_class custom_surface_round_trips_through_yaml
""".split()
#: tests/test_compliant.py: the wall law, the dynamics and the RK4 step against equations written in the test (≈ 1 s)
_COMPLIANT_TESTS = """
    compliant_contact_force_is_the_wall_law compliant_accel_satisfies_the_dynamics
    compliant_step_is_classical_rk4_and_truth compliant_contact_events_are_interpolated_and_worded
    compliant_arguments_defaults_and_critical_damping
    compliant_plane_path_with_a_gradient_that_is_not_unit_length
    compliant_state_types_flags_and_zero_penetration
    compliant_contact_events_do_not_depend_on_the_hold_interval
    compliant_event_speed_in_mm_per_s_to_three_digits
""".split()
#: tests/test_mujoco.py: the model as compiled, tilted walls, the Kelvin–Voigt formulas, every message (≈ 2 s)
_MUJOCO_MODEL_TESTS = """
    locked_hinge_and_slide_joints_are_locked_in_mujoco_too model_defaults_and_settings_as_compiled
    walls_that_are_not_axis_aligned_and_the_force_on_them
    a_corner_two_walls_two_contacts_and_contact_made_when_both_push
    events_of_a_hold_interval_are_those_of_single_mujoco_steps free_space_state_velocity_and_torque
    tau0_is_what_the_first_measurement_sees_and_the_tanh_coulomb_law
    kelvin_voigt_contact_parameters_from_their_formula kelvin_voigt_wall_settings_step_ratios_and_parameters
    stiff_wall_parameters_from_solref_and_solimp every_error_message_of_the_mujoco_plant
    without_mujoco_the_message_says_how_to_install_it
""".split()
#: tests/test_theory.py: (43)–(49) from their definitions, the searches against closed forms, the report's text (≈ 8 s)
_THEORY_TESTS = """
    report_text_line_by_line suggestion_text_line_by_line vec_fmt_and_domain_description
    save_report_and_to_dict planar_closed_form_is_the_arm
    robot_bounds_coarse_grid_every_number_from_the_closed_form
    robot_bounds_refinement_and_branch_and_bound_reach_the_closed_form robot_bounds_grid_size_from_the_budget
    inertia_joints_drops_the_root_and_the_axisymmetric_wrist robot_bounds_with_no_joint_in_h
    visited_bounds_coarse_every_number_from_the_closed_form
    visited_bounds_branch_and_bound_reach_the_closed_form visited_bounds_two_joints_clipped_to_the_box
    check_gains_on_a_scenario_every_quantity_from_its_definition check_gains_notes_radius_and_settings
    scenario_errors_name_the_key certified_radius_frozen_threshold_and_evaluate
    suggest_gains_from_the_definitions an_edge_path_is_built_on_the_scenarios_two_planes
    a_moving_start_x0_and_the_visited_radius certified_radius_below_the_first_bracket
    suggestion_warnings_order_stiffness_and_no_practical_pair report_text_when_a_practical_condition_fails
    frozen_linearisation_by_solving_its_equations frozen_threshold_below_and_above_one
""".split()
X = "tests/test_extensions.py::test_"
#: tests/test_extensions.py without its closed-loop runs and its UR5 builds (≈ 3 s with tests/test_adaptive.py)
_ADAPTIVE_TESTS = """
    regressor_reproduces_pinocchio_inverse_dynamics pseudo_inertia_is_pinocchios_and_inverts
    write_sets_the_model_so_rnea_equals_Y_theta force_free_correction_leaves_the_motion_and_removes_its_force
    schema_defaults_are_the_objects_defaults projection_keeps_estimates_in_bounds_under_noise
    projection_is_the_nearest_point_in_the_gamma_metric adaptation_off_with_true_parameters_is_the_papers_controller
    compiled_adaptive_equals_the_pinocchio_path dead_zone_is_zero_inside_and_shortens_by_delta_outside
    adaptive_variant_takes_the_robot_files_gains
""".split()
SW = "tests/test_sweep.py::test_"
#: tests/test_sweep.py without the runs that kill workers and schedulers, the CLI runs and the 4-run
#: table test (its row-by-row re-run is the chain run_one = a direct run, table = the part files, below)
_SWEEP_TESTS = """
    design_grid_times_lhs_samples random_draws_follow_their_distributions unknown_key_path_is_an_error_naming_it
    a_malformed_axis_is_refused_with_its_whole_message grid_axes_at_their_bounds_and_their_values
    draws_are_the_inverse_cdf_of_their_distribution_at_chosen_points axis_columns_name_each_entry_of_a_vector_axis
    study_size_from_its_definitions_and_the_cap an_axis_path_is_checked_against_the_sections_of_the_base
    a_study_file_every_message_whole_and_its_base_beside_it scalar_metrics_keep_numbers_and_flags_as_floats_only
    run_one_never_raises_a_failure_is_its_result a_study_computes_each_content_once_and_writes_its_folder
    the_table_marks_runs_stopped_part_way_interrupted_and_the_others_pending
    rerun_series_is_the_run_of_the_saved_scenario_partial_when_it_diverges
    the_default_folder_the_scheduler_and_the_time_series_of_run_study
    a_study_made_in_python_writes_a_study_file_that_makes_the_same_runs
    engine_durations_and_the_progress_line_of_a_log_file engine_in_this_process_order_errors_and_a_signal
    a_task_of_a_stopped_command_is_not_started_and_a_lost_scheduler_is_told_apart
    a_signal_during_a_study_keeps_what_finished_and_names_the_stopped_run
    a_run_the_engine_could_not_run_is_a_failed_row_and_the_default_workers
    the_draws_come_from_the_seeded_generator_in_their_documented_order
    a_value_the_scenario_cannot_take_names_the_run_and_every_value
    a_second_signal_and_a_lost_scheduler_stop_a_study_keeping_what_finished
    ctrl_c_marks_the_study_interrupted_and_resumes
""".split()
#: tests/test_workpiece.py without its closed-loop run (the A465 on a groove, ≈ 7 s)
_TASK_WORKPIECE_TESTS = """
    gradient_hessian_and_hessian_vector_against_finite_differences signed_distance_surfaces
    bowl_and_bore_keep_the_robot_inside constraint_jacobian_and_jacobian_dot_against_finite_differences
    custom_surface_errors_name_the_class polyline_visits_the_waypoints_at_rest_and_is_smooth
    raster_pattern_on_a_plane edge_path_stays_on_both_planes whole_path_check_finds_the_worst_time
    force_references_for_any_m scenario_errors_name_the_key tilted_circle_is_refused_naming_time_point_value
    custom_surface_round_trips_through_yaml custom_surface_file_is_relative_to_the_scenario_file
    edge_of_planes_not_at_right_angles_starts_at_the_closest_point_of_their_line
    force_length_problem_and_surface_rows build_workpiece_names_the_key_of_each_refusal
    path_check_over_pieces_sums_samples_names_the_first_worst_and_stops_at_a_non_finite_value
    build_workpiece_gives_the_force_for_every_constraint_and_the_edge_its_planes
""".split()
#: tests/test_baselines.py without its closed-loop runs: the Cartesian laws, the factory and the switches by hand (≈ 2 s)
_CARTESIAN_TESTS = """
    impedance_pushes_with_lambda_d_at_the_desired_point parallel_force_loop_integrates_the_force_error
    switch_free_motion_to_contact spec_defaults_are_the_controllers_defaults impedance_law_by_hand_at_a_moving_state
    parallel_law_by_hand_at_a_moving_state cartesian_laws_by_hand_off_a_square_jacobian
    cartesian_gains_sample_time_and_constraint_are_checked_with_the_whole_message
    make_baseline_passes_each_specs_settings
""".split()
#: tests/test_franka.py: the scene export by hand (rotations, solids, the URDF and the MJCF read back)
_SCENE_TESTS = """
    scene_rotations_quaternion_rpy_and_frame_are_the_rotation workpiece_solids_by_hand_defaults_and_refusals
    workpiece_urdf_geometry_names_and_header scene_mjcf_of_joints_about_x_and_about_a_tilted_axis
    scene_mjcf_settings_solids_and_refusals
""".split()
#: tests/test_fast_paths.py: the figure drawer forked before the run, and the figures drawn in parallel
_DRAWER_TESTS = "figures_drawn_in_parallel_are_the_same_files a_figure_drawer_started_before_the_run_writes_the_same_files".split()
#: tests/test_stream.py: the writer and the streamed metrics on hand-written chunks (no simulation, no signal)
_STREAM_TESTS = """
    writer_streams_every_row_exactly_and_flushes_each_chunk writer_copies_the_loops_arrays
    rows_written_before_a_kill_9_are_in_the_file long_run_keeps_every_strideth_row_and_streams_its_metrics
    streaming_metrics_equal_compute_metrics_for_any_chunking metrics_streamed_per_sample_against_their_definitions
    streaming_metrics_of_no_sample_after_the_transient_and_metrics_of metrics_of_a_streamed_and_an_ordinary_result
    a_run_with_no_row_leaves_a_header_only_file a_file_that_cannot_be_written_is_an_output_error_naming_it
    abort_closes_the_file_and_keeps_its_rows stride_two_keeps_every_other_row_and_a_missing_status_is_ok
    streamed_metrics_at_the_ties_of_their_windows_and_tolerances non_finite_values_in_a_later_chunk_drop_their_metrics
    metrics_of_a_streamed_result_reads_the_file_only_when_it_must
    streamed_metrics_of_few_samples_and_runs_that_start_or_end_at_zero
""".split()
#: tests/test_outputs.py: the figures of a hand-made run, their lines against its signals
_FIGURE_TESTS = """
    fig2_plots_q_tilde_and_z_of_every_joint_over_the_plot_window
    fig3_plots_the_cartesian_errors_and_the_measured_and_desired_force
    force_figure_plots_each_constraints_lambda_and_the_tangential_force
    lyapunov_figure_plots_v_and_the_state_norm_on_a_log_scale figure_panels_are_placed_by_fixed_margins
    constraint_labels_of_every_surface_kind constraint_labels_name_each_surface
    figure_jobs_from_the_argument_the_environment_and_the_machine save_all_writes_the_figures_of_the_run_forked_or_not
    figures_are_black_and_white_at_their_sizes save_all_returns_in_the_calling_process_only
""".split()
#: tests/test_report.py without the runs, the compare and the browser (hand-made folders and results)
_REPORT_TESTS = """
    decimate_minmax_keeps_extremes_and_ends events_mark_saturation_spans_and_divergence
    cli_report_errors_name_the_folder meshes_resolve_through_the_installed_package_and_dist_urls
    a_missing_mesh_is_named_and_the_arm_still_drawn surfaces_are_drawn_as_themselves the_camera_frames_the_task
    panels_and_colours_for_any_number run_figures_trace_the_signals_under_their_panel_titles
    run_figures_layout_window_axes_and_log_scales panel_letters_of_many_joints
    overview_of_two_constraints_names_and_colours_each lyapunov_plot_leaves_out_values_that_are_not_positive
    events_are_drawn_in_every_panel_and_labelled_in_the_first compare_figures_overlay_the_controllers_errors_and_torques
    decimate_minmax_keeps_first_min_and_max_of_every_bucket traces_are_decimated_to_at_most_1500_points_keeping_the_spike
    contact_and_desired_force_of_an_old_run_folder controller_colours_avoid_the_reserved_hues_and_alternate_lightness
    page_readout_numbers_are_the_csv_values_at_each_frame page_figures_are_the_csv_columns
    page_tables_show_the_values_of_metrics_json report_of_a_diverged_and_of_an_interrupted_hand_made_run
    compare_page_data_selector_and_table_are_compare_csvs compare_folder_errors_name_the_file
    run_folder_errors_name_the_file run_events_saturation_spans_per_joint_and_the_end_of_a_run
    formatting_of_the_page_values compare_scene_is_built_from_the_first_run_with_opaque_controller_colours
    compare_traces_are_decimated_above_1200_samples plot_windows_include_samples_at_their_ends_to_1e_9
    compare_events_merge_only_the_same_kind_within_1e_9 controller_colours_past_the_eight_follow_the_golden_angle
    without_meshcat_the_report_says_how_to_install_it run_events_at_the_limit_exactly_and_of_short_runs
    page_selector_and_missing_mesh_note decimate_minmax_default_limit_and_float_output
    contact_force_of_an_old_run_folder_has_the_normal_force_along_any_push_direction
    run_folder_messages_whole_and_a_one_sample_run
""".split()
#: tests/test_study_report.py on hand-made study folders (not the real study of its first test)
_STUDY_REPORT_TESTS = """
    study_report_of_a_damaged_folder_names_the_file worst_run_keys_diverged_by_time_then_the_largest_force_error
    study_tables_are_the_values_of_runs_parquet study_status_from_the_folder_and_worst_given
    study_folder_errors_name_the_file success_map_counts_each_cell_and_colours_the_ok_fraction
    worst_runs_figure_draws_the_kept_series_or_the_rerun study_report_figures_are_png_images
    study_summary_table_whole_with_a_metric_no_run_has worst_table_of_a_key_listed_twice_shows_its_first_row
    worst_table_rows_of_diverged_and_ok_runs study_folder_messages_whole
""".split()
CP = "tests/test_compare.py::test_"
#: tests/test_compare.py's tests of the table, the specs and compare() on 20 ms runs in this process
_COMPARE_TESTS = """
    baselines_inherit_the_scenarios_gains unknown_controller_is_a_clear_error cells_of_the_csv_and_of_the_text_table
    saturated_time_after_the_transient_from_the_actuators_or_the_flags
    a_row_holds_every_metric_nan_when_missing_and_the_divergence the_comparison_csv_and_text_table_whole
    controller_specs_of_the_extensions_and_unknown_names compare_in_this_process_rows_from_each_runs_metrics
    an_interrupted_compare_keeps_the_finished_runs_and_the_partial_one
    the_overlaid_figures_draw_each_run_over_its_plot_window a_controllers_run_as_an_engine_task_from_its_mapping
    the_plot_window_of_a_run_with_its_tolerance compare_on_the_engine_rows_in_order_the_workers_and_its_progress
""".split()
#: the gain map's executor and grid of tests/test_theory.py (its CLI run of a 2 × 2 grid, with the theory's
#: bounds search, is left out: tests/test_gain_tools.py runs the cells and the map on a stand-in report)
_GAIN_MAP_TESTS = """map_executor_keeps_order parse_grid_rejects_bad_input
    map_executor_runs_a_small_map_in_process_and_a_large_one_on_the_cluster""".split()
#: the surfaces' and controllers' value-by-value tests (≈ 4 s together)
_CORE = ["tests/test_surfaces.py", "tests/test_controllers.py"]
C = "tests/test_compliant.py::test_"
FR = "tests/test_franka.py::test_"
#: tests/test_franka.py without pylibfranka or franka-sim: the URL, the thresholds, the conversions (≈ 0.1 s)
_FRANKA_TESTS = """
    franka_url franka_url_every_option_and_value collision_thresholds_from_the_safety_section
    normal_force_and_rate_limit_by_hand
    missing_pylibfranka_is_a_dependency_error
""".split()
TH = "tests/test_theory.py::test_"
GROUPS: dict[str, tuple[list[str], list[str]]] = {
    "control": (["control/hybrid_law.py", "control/hybrid_observer.py", "control/full_state.py",
                 "control/backward_difference.py", "control/dirty_derivative.py"],
                ["tests/test_oracle_hybrid_law.py",
                 "tests/test_fast_paths.py::test_controller_m1_fast_branch_equals_general_branch",
                 "tests/test_fast_paths.py::test_lyapunov_by_kinetic_energy_equals_quadratic_form",
                 "tests/test_baselines.py::test_backward_difference_reproduces_the_difference_quotient_exactly_on_a_ramp",
                 "tests/test_baselines.py::test_dirty_derivative_filter",
                 "tests/test_baselines.py::test_full_state_uses_the_tachometer_only",
                 "tests/test_baselines.py::test_hybrid_law_reproduces_the_paper_controllers_torque",
                 "tests/test_baselines.py::test_switch_free_motion_to_contact",
                 P + "test_object_validators_at_their_bound",
                 "tests/test_compiled.py", *_CORE]),
    #: with the cylinder, bowl and plug-in tests of tests/test_workpiece.py (≈ 1 s)
    "surfaces": (["task/surfaces.py"], ["tests/test_oracle_hybrid_law.py", *_CORE,
                                   *("tests/test_workpiece.py::test_" + t for t in _WORKPIECE_TESTS)]),
    "robot": (["model/robot.py"], ["tests/test_robot.py", "tests/test_oracle_hybrid_law.py::test_oracle_blocks_against_independent_checks",
                             "tests/test_robot_setup.py", "tests/test_scenario_robot.py",
                             *_CORE]),
    "reference": (["task/reference.py"], ["tests/test_reference.py",
                                     "tests/test_fast_paths.py::test_joint_reference_square_newton_equals_least_squares_path",
                                     "tests/test_fast_paths.py::test_joint_reference_far_sample_and_unreachable_point_take_the_general_path",
                                     P + "test_validator_at_its_bound", P + "test_object_validators_at_their_bound",
                                     "tests/test_workpiece.py::test_polyline_visits_the_waypoints_at_rest_and_is_smooth",
                                     "tests/test_workpiece.py::test_raster_pattern_on_a_plane",
                                     "tests/test_workpiece.py::test_edge_path_stays_on_both_planes",
                                     "tests/test_workpiece.py::test_whole_path_check_finds_the_worst_time",
                                     "tests/test_workpiece.py::test_force_references_for_any_m",
                                     "tests/test_workpiece.py::test_scenario_errors_name_the_key",
                                     "tests/test_workpiece.py::test_tilted_circle_is_refused_naming_time_point_value",
                                     "tests/test_refcache.py", "tests/test_redundancy.py"]),
    "rigid": (["plants/rigid.py", "plants/base.py", "plants/__init__.py"],
              [P + "test_rigid_plant_rk4_is_fourth_order", P + "test_contact_event_is_timed_inside_its_step",
               P + "test_object_validators_at_their_bound",
               "tests/test_fast_paths.py::test_plant_flat_fast_path_equals_general_path",
               "tests/test_fast_paths.py::test_plant_kkt_matches_the_multiplier_formula",
               "tests/test_closed_loop.py::test_static_equilibrium_gives_lambda_d",
               "tests/test_closed_loop.py::test_rigid_plant_logs_when_lambda_turns_negative",
               "tests/test_compiled.py", "tests/test_rigid.py", *(C + t for t in _COMPLIANT_TESTS)]),
    "compliant": (["plants/compliant.py"],
                  [P + "test_compliant_plant_rk4_is_fourth_order_in_free_space", P + "test_object_validators_at_their_bound",
                   "tests/test_compliant.py::test_contact_law_pushes_never_pulls_and_friction_opposes_sliding",
                   "tests/test_compliant.py::test_bad_compliant_input_names_the_key",
                   "tests/test_compliant.py::test_truth_reports_penetration_as_drift_not_distance",
                   "tests/test_compliant.py::test_plane_fast_path_is_the_general_law",
                   "tests/test_rigid.py", *(C + t for t in _COMPLIANT_TESTS)]),
    #: the MuJoCo plant: tests/test_mujoco.py without its two closed-loop runs of 8 s and 18 s (the CLI
    #: run and the testbed), whose plant code the other tests reach
    "mujoco": (["plants/mujoco.py"],
               [*(M + t for t in _MUJOCO_TESTS), P + "test_mujoco_contact_force_on_a_tilted_wall",
                "tests/test_rigid.py", *(C + t for t in _COMPLIANT_TESTS), *(M + t for t in _MUJOCO_MODEL_TESTS)]),
    "loop": (["sim/loop.py"], [P + "test_switch_acts_at_the_first_sample_at_or_after_its_time",
                           P + "test_contact_event_is_timed_inside_its_step",
                           "tests/test_fast_paths.py::test_divergence_screen_passes_exactly_when_check_finds_nothing",
                           "tests/test_closed_loop.py::test_static_equilibrium_gives_lambda_d",
                           "tests/test_closed_loop.py::test_timeseries_columns_exactly",
                           "tests/test_closed_loop.py::test_paper_gains_stop_with_a_clear_message",
                           "tests/test_closed_loop.py::test_rigid_plant_logs_when_lambda_turns_negative",
                           "tests/test_closed_loop.py::test_free_motion_controller_m0_tracks",
                           "tests/test_fast_loop.py", "tests/test_loop.py"]),
    "theory": (["theory/bounds.py", "theory/trajectory.py", "theory/linearisation.py", "theory/conditions.py",
                "theory/check.py", "theory/text.py", "theory/advice.py", "theory/__init__.py"],
               ["tests/test_gain_tools.py", "tests/test_theorem_bounds.py",
                               "tests/test_theory.py::test_planar_model_is_the_closed_form",
                               "tests/test_theory.py::test_planar_bounds_match_closed_form_within_search_error",
                               "tests/test_theory.py::test_coarse_grid_bound_is_honest",
                               "tests/test_theory.py::test_tensor_norm_against_brute_force",
                               "tests/test_theory.py::test_gain_pair_failing_43_is_reported",
                               "tests/test_theory.py::test_sample_time_bound_numerically",
                               "tests/test_theory.py::test_frozen_linearisation_predicts_divergence",
                               *_CORE, *(TH + t for t in _THEORY_TESTS)]),
    "sensors": (["plants/sensors.py"], ["tests/test_sensors.py", P + "test_sensor_noise_streams_reproducible_and_independent",
                                 P + "test_validator_at_its_bound", P + "test_object_validators_at_their_bound"]),
    #: results.py: tests/test_results.py (hand-written series, every metric from its definition) and two
    #: tests of a real run's columns and CSV (≈ 1 s together)
    "metrics": (["results/result.py"], ["tests/test_results.py",
                                 "tests/test_closed_loop.py::test_timeseries_columns_exactly",
                                 "tests/test_outputs.py::test_csv_round_trips_every_value_exactly"]),
    # ---- the modules added in the fourth round and the rest of the package (every module is in a group:
    # tests/test_architecture.py checks it)
    #: the momentum observer of ``force_source: estimated``: one step against its formula at a moving state
    "force_estimation": (["control/force_estimation.py"],
                         ["tests/test_force_estimation.py",
                          "tests/test_extensions.py::test_momentum_observer_recovers_a_known_external_torque"]),
    #: the adaptive variant: its regressor, projection, friction modes and the compiled path
    "adaptive": (["control/adaptive.py"], ["tests/test_adaptive.py", *(X + t for t in _ADAPTIVE_TESTS)]),
    #: the other controllers and the controller plumbing
    "control_other": (["control/base.py", "control/cartesian.py", "control/factory.py", "control/impedance.py",
                       "control/parallel.py", "control/wrapper.py", "control/friction.py", "control/__init__.py"],
                      [*("tests/test_baselines.py::test_" + t for t in _CARTESIAN_TESTS),
                       *(X + t for t in ("friction_compensation_adds_coulomb_and_contact_terms_by_hand",
                                         "friction_compensation_refuses_bad_settings_and_reads_the_inner_controller_through"))]),
    #: the safety rules and the timing figures of deploy (tests/test_safety.py, ≈ 1 s)
    "safety": (["hardware/safety.py"], ["tests/test_safety.py",
                                        "tests/test_realtime.py::test_each_safety_rule_trips_when_provoked_and_not_before",
                                        "tests/test_realtime.py::test_safety_section_is_validated"]),
    #: the robot side: the interface, the simulated robot, the UDP client, the real-time settings, franka's pure
    #: functions (its adapter needs pylibfranka and a franka-sim server: test_franka.py skips those), in-process
    #: robots and loopback sockets only (≈ 5 s; the server and deploy tests reach the simulated robot too, but
    #: at ≈ 15 s a mutant they are left to the deploy group)
    "hardware": (["hardware/interface.py", "hardware/simrobot.py", "hardware/udp_client.py", "hardware/franka.py",
                  "hardware/realtime.py", "hardware/__init__.py"],
                 ["tests/test_simrobot.py", "tests/test_udp_client.py", "tests/test_protocol.py",
                  *(FR + t for t in _FRANKA_TESTS),
                  "tests/test_deploy_safety.py::test_robot_clips_torque_and_rate_and_bounds_the_brake",
                  "tests/test_realtime.py::test_realtime_settings_are_reported_in_one_line"]),
    #: deploy, the server and the wire protocol: hand-built datagrams, an in-process server on loopback, the
    #: loop against a scripted in-process robot (≈ 10 s; the subprocess tests of test_realtime.py and
    #: test_deploy_safety.py check the same end to end, outside mutmut's reach)
    "deploy": (["hardware/deploy.py", "hardware/server.py", "hardware/protocol.py"],
               ["tests/test_protocol.py", "tests/test_server.py", "tests/test_deploy.py", "tests/test_safety.py",
                "tests/test_realtime.py::test_stalled_controller_trips_the_watchdog",
                "tests/test_deploy_safety.py::test_garbage_measurement_trips_the_supervisor_and_keeps_the_data",
                "tests/test_deploy_safety.py::test_divergence_brakes_before_the_diagnostics_and_a_trip_wins"]),
    #: sweeps: the study's runs and content keys, resume, the engine (a local Dask cluster: slow)
    "studies": (["studies/sweep.py", "studies/study.py", "studies/engine.py", "studies/__init__.py"],
                ["tests/test_study_keys.py", *(SW + t for t in _SWEEP_TESTS)]),
    #: without the module fixture's six 1.5 s runs and the CLI runs that draw figures (≈ 5 s)
    "compare": (["studies/compare.py"], [*(CP + t for t in _COMPARE_TESTS),
                                         "tests/test_ident.py::test_compare_nominal_model_entry"]),
    #: the gain map: outcomes, worst cases, the CSV and the figure's limits
    "gain_map": (["studies/gain_map.py"], ["tests/test_gain_tools.py", *(TH + t for t in _GAIN_MAP_TESTS)]),
    #: the per-process cache of solved references: every field that changes the solution changes the key
    "refcache": (["task/refcache.py"], ["tests/test_refcache.py"]),
    #: the workpiece, the pose reference, the force split and the exported scene (≈ 3 s: without the groove's
    #: closed-loop run of tests/test_workpiece.py; the scene's MuJoCo checks of tests/test_franka.py)
    "task": (["task/redundancy.py", "task/workpiece.py", "task/forces.py", "task/scene_export.py", "task/__init__.py"],
             ["tests/test_redundancy.py", *("tests/test_workpiece.py::test_" + t for t in _TASK_WORKPIECE_TESTS),
              "tests/test_franka.py::test_workpiece_urdf_solids_have_the_surface_as_boundary",
              "tests/test_franka.py::test_hollow_workpieces_are_refused",
              "tests/test_franka.py::test_scene_mjcf_is_the_robot_model", "tests/test_forces.py",
              *("tests/test_franka.py::test_" + t for t in _SCENE_TESTS),
              "tests/test_bad_input.py::test_chunked_path_check_equals_the_whole"]),
    #: the HTML reports on hand-made run, compare and study folders (the page's JSON and tables against the
    #: CSV, metrics.json, compare.csv and runs.parquet; the plots' data against the signals), the scene's
    #: geometry; without the real runs and study and the Chromium tests (≈ 15 s)
    "report": (["report/__init__.py", "report/plots.py", "report/scene.py", "report/study.py",
                "report/study_figures.py"],
               [*("tests/test_report.py::test_" + t for t in _REPORT_TESTS),
                *("tests/test_study_report.py::test_" + t for t in _STUDY_REPORT_TESTS)]),
    #: the Numba kernels themselves are compiled (mutmut's trampolines cannot enter them): their glue is
    #: mutated with ``run --compiled``; the kernels are checked value by value against Pinocchio there
    "kernels": (["kernels.py"], ["tests/test_compiled.py", "tests/test_fast_loop.py", "tests/test_rigid.py"]),
    #: the writer on hand-written chunks (rows read back with the csv module, flushing, kill -9, the
    #: preview's stride, the streamed metrics against compute_metrics) and the figures' line data against
    #: the signals, without the runs and the real signals of the two files (≈ 4 s)
    "results_io": (["results/figures.py", "results/stream.py", "results/drawer.py", "results/__init__.py"],
                   ["tests/test_results.py", *("tests/test_stream.py::test_" + t for t in _STREAM_TESTS),
                    *("tests/test_outputs.py::test_" + t for t in _FIGURE_TESTS),
                    *("tests/test_fast_paths.py::test_" + t for t in _DRAWER_TESTS)]),
    "sim": (["sim/experiment.py", "sim/preflight.py", "sim/testbed.py", "sim/__init__.py"],
            ["tests/test_closed_loop.py", "tests/test_testbed.py", "tests/test_baselines.py"]),
    #: parameter identification (the excitation, the regressor, the physically consistent fit)
    "ident": (["ident/__init__.py", "ident/excitation.py", "ident/regressor.py", "ident/filtering.py", "ident/fit.py",
               "ident/report.py", "model/inertia.py"], ["tests/test_ident.py"]),
    "scenario": (["scenario.py", "errors.py", "model/model_error.py", "model/__init__.py", "robots/__init__.py",
                  "__init__.py", "__main__.py"],
                 ["tests/test_scenario_cli.py", "tests/test_scenario_robot.py", "tests/test_testbed.py",
                  P + "test_validator_at_its_bound", P + "test_object_validators_at_their_bound"]),
    #: the output folders, atomic files, strict YAML, JSON values, signals, progress bars (≈ 14 s a pass)
    "util": (["util/atomic.py", "util/interrupt.py", "util/jsonable.py", "util/moved.py", "util/outdir.py",
              "util/yamlio.py", "util/progress.py", "util/human.py", "util/forked.py", "util/__init__.py"],
             ["tests/test_output_folders.py", "tests/test_strict_yaml.py", "tests/test_json_values.py",
              "tests/test_interruption.py", "tests/test_progress_bars.py",
              "tests/test_trust.py::test_yaml_1e_notation_is_a_number",
              "tests/test_trust.py::test_duplicated_key_names_both_lines",
              "tests/test_trust.py::test_lock_detects_a_second_process",
              "tests/test_architecture.py::test_moved_modules_import_from_their_old_path_with_a_warning",
              "tests/test_architecture.py::test_the_finder_of_moved_paths_is_installed_once_and_first",
              "tests/test_properties.py::test_duration_text_changes_unit_at_two_minutes_and_two_hours",
              "tests/test_api.py::test_progress_in_a_notebook_is_tqdm_auto"]),
    "cli": (["cli/__init__.py", "cli/common.py", "cli/compare.py", "cli/docgen.py", "cli/gains.py",
             "cli/hardware.py", "cli/main.py", "cli/report.py", "cli/run.py", "cli/scenario.py", "cli/scene.py",
             "cli/sweep.py", "cli/identify.py", "cli/excite.py"],
            ["tests/test_scenario_cli.py", "tests/test_docs.py", "tests/test_outputs.py"]),
}


def _copy_tree(dest: Path) -> None:
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("src", "tests"):
        shutil.copytree(ROOT / name, dest / name, ignore=ignore)
    shutil.copy2(ROOT / "pyproject.toml", dest / "pyproject.toml")


#: mutmut stops a mutant's tests after (t_tests + 1 s) × multiplier × 2 CPU seconds (its default
#: multiplier, 15, lets a mutant that makes a loop endless burn half a minute per second of tests);
#: CPU time does not grow with the machine's load, so a small multiplier is safe
TIMEOUT_MULTIPLIER = 4.0


def _configure(dest: Path, files: list[str], tests: list[str]) -> None:
    """Replace the [tool.mutmut] table of the copy's pyproject with this group's selection."""
    py = (dest / "pyproject.toml").read_text()
    py = re.sub(r"\n\[tool\.mutmut\][^\[]*", "\n", py)
    tests = [t for t in tests if (ROOT / t.split("::")[0]).is_file()]
    py += ("\n[tool.mutmut]\nsource_paths = [\"src\"]\n"
           f"only_mutate = {json.dumps(['*forcectl/' + f for f in files])}\n"
           f"pytest_add_cli_args_test_selection = {json.dumps(tests)}\n"
           f"timeout_multiplier = {TIMEOUT_MULTIPLIER}\n")
    (dest / "pyproject.toml").write_text(py)


#: by default the tests run the pure-Python (Pinocchio) path, the one mutated here and the one CI runs
#: without Numba; ``run --compiled`` keeps the compiled kernels (forcectl.kernels) on, so that the glue
#: code around them (the ``compiled`` branches of plants/rigid.py and control/hybrid_observer.py) is
#: exercised, and tests/test_compiled.py checks it against the Python path
_ENV = {**os.environ, "PYTHONWARNINGS": "ignore", "FORCECTL_COMPILED": "0"}


def _mutmut(dest: Path, *args: str, capture: bool = False) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("mutmut")
    return subprocess.run([str(exe), *args], cwd=dest, text=True,
                          capture_output=capture, env=_ENV)


def _results(dest: Path) -> dict[str, str]:
    """Mutant name → status, read from mutmut's ``.meta`` files (what ``mutmut results --all`` prints)."""
    from mutmut.stats import status_by_exit_code

    res = {}
    for meta in sorted((dest / "mutants").rglob("*.py.meta")):
        try:
            codes = json.loads(meta.read_text()).get("exit_code_by_key", {})
        except ValueError:  # being rewritten by a run in progress
            continue
        for name, code in codes.items():
            res[name] = status_by_exit_code[code]
    return res


_FUNCS: dict[Path, dict[str, list[str]]] = {}


def _functions(src: Path) -> dict[str, list[str]]:
    """name → source lines of every function in a mutated file (parsed once per file)."""
    import ast

    if src not in _FUNCS:
        text = src.read_text()
        lines = text.splitlines()
        _FUNCS[src] = {node.name: lines[node.lineno - 1:node.end_lineno] for node in ast.walk(ast.parse(text))
                       if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and "__mutmut_" in node.name}
    return _FUNCS[src]


def _diff(dest: Path, name: str) -> str:
    """The mutant as a unified diff against the original function (from the mutated source mutmut wrote)."""
    import difflib

    module, _, func = name.rpartition(".")
    src = dest / "mutants" / "src" / Path(*module.split(".")).with_suffix(".py")
    if not src.is_file():  # a package's own module: PKG/__init__.py
        src = dest / "mutants" / "src" / Path(*module.split(".")) / "__init__.py"
    funcs = _functions(src)
    base = func.rsplit("__mutmut_", 1)[0]
    orig, mut = funcs.get(base + "__mutmut_orig"), funcs.get(func)
    if orig is None or mut is None:
        return f"(source of {name} not found)"
    d = difflib.unified_diff(orig[1:], mut[1:], lineterm="", n=0)
    return "\n".join(line for line in list(d)[2:] if not line.startswith("@@"))


def run(group: str, children: int, only: list[str] | None = None, again: bool = False,
        redo: bool = False, compiled: bool = False, tests: list[str] | None = None) -> None:
    """Mutate ``group`` in its scratch copy and run its tests against every mutant.

    ``only``: mutmut name patterns (``forcectl.sim.loop.x_simulate__mutmut_*``); only those mutants are
    (re-)run. ``again``: keep the scratch copy and its results, refresh the source and tests from the
    working tree (mutmut re-collects the stats of new or changed tests), e.g. to re-check the
    survivors of a finished run after adding tests that kill them. ``redo``: with ``again``, re-run
    the mutants that survived or had no tests in the last run. ``tests``: a test selection for this
    run instead of the group's (a subset, to re-check survivors faster: a mutant it leaves alive may
    still be killed by the rest, and counts as survived).
    """
    files, group_tests = GROUPS[group]
    tests = tests or group_tests
    dest = WORK / group
    if redo and (dest / "mutants").is_dir():
        again = True
        only = [*(only or []), *(n for n, st in _merged(dest).items() if st in ("survived", "no tests"))]
        if not only:
            print(f"{group}: nothing survived")
            return
    if again and (dest / "mutants").is_dir():
        # mutmut re-collects which tests call which function only for the test files that changed;
        # a changed source can add functions that unchanged tests call: collect them all again
        (dest / "mutants" / "mutmut-stats.json").unlink(missing_ok=True)
        for name in ("src", "tests"):
            shutil.rmtree(dest / name)
            shutil.copytree(ROOT / name, dest / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        shutil.copy2(ROOT / "pyproject.toml", dest / "pyproject.toml")
    else:
        _copy_tree(dest)
        subprocess.run(["git", "init", "-q", "."], cwd=dest, check=False)
    _configure(dest, files, tests)
    env = {k: v for k, v in _ENV.items() if not (compiled and k == "FORCECTL_COMPILED")}
    with open(dest / "run.log", "a" if again else "w") as log:
        subprocess.run([str(Path(sys.executable).with_name("mutmut")), "run", "--max-children", str(children),
                        *(only or [])], cwd=dest, stdout=log, stderr=subprocess.STDOUT, text=True, env=env)
    res = _merged(dest)
    (dest / "results.json").write_text(json.dumps(res, indent=1, ensure_ascii=False))
    print(summary_line(group, res))


def _merged(dest: Path) -> dict[str, str]:
    """The latest verdict of every mutant over all runs of a scratch copy.

    mutmut drops its cached verdicts when the test selection changes (``run --again`` after adding
    tests), and re-runs only the mutants named; the others come back "not checked". A verdict of an
    earlier run stands until a later run checks that mutant again (tests are only ever added, so a
    killed mutant stays killed); the union is kept in ``results.json``.
    """
    old = {}
    if (dest / "results.json").is_file():
        old = json.loads((dest / "results.json").read_text())
    new = _results(dest)
    return {name: (st if st != "not checked" or name not in old else old[name]) for name, st in new.items()}


def counts(res: dict[str, str]) -> dict[str, int]:
    c: dict[str, int] = {}
    for s in res.values():
        c[s] = c.get(s, 0) + 1
    return c


def summary_line(group: str, res: dict[str, str]) -> str:
    c = counts(res)
    total = len(res)
    killed = c.get("killed", 0) + c.get("timeout", 0)
    return (f"| {group} | {total} | {killed} | {c.get('survived', 0)} | {c.get('no tests', 0)} | "
            f"{100.0 * killed / max(total, 1):.1f} % |")


def survivors(group: str, all_: bool = False) -> None:
    """The surviving and untested mutants of a finished run, each with its diff (Markdown); those
    listed as equivalent only with ``all_``."""
    dest = WORK / group
    res = _merged(dest)
    eq = {} if all_ else equivalent()
    for name, status in res.items():
        if status in ("survived", "no tests") and name not in eq:
            print(f"- `{name}` ({status})\n\n```diff\n{_diff(dest, name)}\n```\n")


#: the mutants judged equivalent (they change nothing a caller can observe), one per line:
#: ``forcectl.module.function__mutmut_N  reason``; tests/MUTATION.md gives the reasons in prose
EQUIVALENT = ROOT / "tests" / "mutation_equivalent.txt"


def equivalent() -> dict[str, str]:
    """Mutant name → the reason it is equivalent (from :data:`EQUIVALENT`)."""
    out = {}
    if EQUIVALENT.is_file():
        for line in EQUIVALENT.read_text().splitlines():
            line = line.strip()
            if line and not line.startswith("#"):
                name, _, why = line.partition(" ")
                out[name] = why.strip()
    return out


def score_row(group: str, res: dict[str, str], eq: dict[str, str]) -> str:
    """One row of the report's table: mutants, checked, killed, survived, no tests, equivalent, score.

    The score is killed / (checked − equivalent); a mutant listed as equivalent that a test kills
    counts as killed (and is not subtracted).
    """
    c = counts(res)
    killed = c.get("killed", 0) + c.get("timeout", 0)
    surv = [n for n, st in res.items() if st == "survived"]
    untested = [n for n, st in res.items() if st == "no tests"]
    n_eq = sum(1 for n in surv + untested if n in eq)
    checked = killed + len(surv) + len(untested)
    denom = checked - n_eq
    files = ", ".join(f"`{f}`" for f in GROUPS[group][0])
    return (f"| {group} | {files} | {len(res)} | {checked} | {killed} | {len(surv)} | {len(untested)} | {n_eq} | "
            f"{killed}/{denom} = {100.0 * killed / max(denom, 1):.1f} % |")


def score() -> None:
    eq = equivalent()
    print("| group | files | mutants | checked | killed | survived | no tests | equivalent | "
          "killed / (checked − equivalent) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for group in GROUPS:
        if (WORK / group / "mutants").is_dir():
            print(score_row(group, _merged(WORK / group), eq))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list")
    r = sub.add_parser("run")
    r.add_argument("groups", nargs="+", choices=list(GROUPS))
    r.add_argument("--children", type=int, default=os.cpu_count() or 2)
    r.add_argument("--only", nargs="+", metavar="PATTERN", help="mutmut mutant-name patterns to (re-)run")
    r.add_argument("--redo", action="store_true",
                   help="re-run the survivors and the untested mutants of the last run (implies --again)")
    r.add_argument("--compiled", action="store_true",
                   help="keep the Numba kernels on (FORCECTL_COMPILED unset): checks the compiled branches' glue")
    r.add_argument("--again", action="store_true",
                   help="keep the scratch copy and its results; refresh source and tests from the working tree")
    r.add_argument("--tests", nargs="+", metavar="TEST",
                   help="test selection for this run instead of the group's (a faster subset for re-checks)")
    s = sub.add_parser("survivors")
    s.add_argument("group", choices=list(GROUPS))
    s.add_argument("--all", action="store_true", help="also the mutants listed as equivalent")
    sub.add_parser("score")
    a = ap.parse_args()
    if a.cmd == "list":
        for g, (files, tests) in GROUPS.items():
            print(f"{g}: {' '.join(files)}  <-  {' '.join(tests)}")
    elif a.cmd == "run":
        for g in a.groups:
            run(g, a.children, a.only, a.again, a.redo, a.compiled, a.tests)
    elif a.cmd == "survivors":
        survivors(a.group, a.all)
    else:
        score()


if __name__ == "__main__":
    main()
