<?xml version="1.0"?>
<!--
  SM2P MAVLink dialect: the co-pilot companion's advice, the mission control's cloud-ceiling report and
  the simulator-only pilot report. It includes common.xml, so one generated module speaks both.

  Message ids: the private range 27700-27799 reserved by this project (27700-27702 used). No dialect in
  pymavlink's all.xml uses this range; tests/test_dialect.py checks ids, message names and enum names
  against all.xml so a future pymavlink that claims them fails the test suite, not a flight.

  Conventions (as in common.xml): latitude/longitude WGS84 in degE7 (int32); altitudes in metres above
  mean sea level (MSL); heading/yaw in radians from north, clockwise, wrapped to [-pi, pi); speeds in
  m/s; step = index of the 5 s decision epoch since the autopilot booted (step k starts at
  time_boot_ms = 5000 * k). "Unknown" is INT32_MAX for degE7 fields, NaN for floats, UINT16_MAX /
  UINT32_MAX for unsigned counters, as in common.xml.
-->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <enums>
    <enum name="SM2P_PILOT_ACTION">
      <description>A pilot action of the helicopter model (paper eq. 2). Values equal scenarios.helicopter.Action. Each action sets its own rate for the whole 5 s step and the other two rates to zero.</description>
      <entry value="0" name="SM2P_PILOT_ACTION_ACCELERATE">
        <description>Forward acceleration +4 m/s^2 (default vehicle), speed clipped to [0, v_max].</description>
      </entry>
      <entry value="1" name="SM2P_PILOT_ACTION_DECELERATE">
        <description>Forward acceleration -4 m/s^2.</description>
      </entry>
      <entry value="2" name="SM2P_PILOT_ACTION_CLIMB">
        <description>Vertical rate +6 m/s. From the ground (after a landing) this is the take-off.</description>
      </entry>
      <entry value="3" name="SM2P_PILOT_ACTION_DESCEND">
        <description>Vertical rate -6 m/s.</description>
      </entry>
      <entry value="4" name="SM2P_PILOT_ACTION_TURN_LEFT">
        <description>Turn rate -4 deg/s (counter-clockwise seen from above).</description>
      </entry>
      <entry value="5" name="SM2P_PILOT_ACTION_TURN_RIGHT">
        <description>Turn rate +4 deg/s (clockwise seen from above).</description>
      </entry>
      <entry value="6" name="SM2P_PILOT_ACTION_HOLD">
        <description>All rates zero (the empty slot of the paper's action list): keep speed, heading and altitude.</description>
      </entry>
      <entry value="7" name="SM2P_PILOT_ACTION_LAND">
        <description>Touch down vertically where the aircraft is (landing POMDP). Succeeds over a landing zone with height above terrain at most 75 m and speed below 10 m/s; otherwise the landing fails.</description>
      </entry>
      <entry value="255" name="SM2P_PILOT_ACTION_NONE">
        <description>No action: no advice was available.</description>
      </entry>
    </enum>
    <enum name="SM2P_MISSION_ACTION">
      <description>The mission planner's (SSP) current action.</description>
      <entry value="0" name="SM2P_MISSION_ACTION_NONE">
        <description>No mission action (no mission policy yet, or the mission is complete).</description>
      </entry>
      <entry value="1" name="SM2P_MISSION_ACTION_MOVE">
        <description>move(v, v'): fly along a roadmap edge to the target vertex.</description>
      </entry>
      <entry value="2" name="SM2P_MISSION_ACTION_PICK_UP">
        <description>pick-up: land in the target victim's landing zone and take the victim on board.</description>
      </entry>
      <entry value="3" name="SM2P_MISSION_ACTION_GIVE_UP">
        <description>give-up: the dead-end action of the fixed-cost SSP (no feasible mission left); the trajectory planner flies toward the hospital.</description>
      </entry>
    </enum>
    <enum name="SM2P_ADVICE_FLAGS" bitmask="true">
      <description>Flags of an SM2P_ADVICE message.</description>
      <entry value="1" name="SM2P_ADVICE_FLAGS_LANDING_MODEL">
        <description>The advice comes from the landing POMDP (mission action pick-up), not the navigation POMDP.</description>
      </entry>
      <entry value="2" name="SM2P_ADVICE_FLAGS_STALE">
        <description>The planner missed this step's deadline: the advice is the best action of an older tree.</description>
      </entry>
      <entry value="4" name="SM2P_ADVICE_FLAGS_REPLANNING">
        <description>The mission planner is replanning (the roadmap or the victims changed); the mission action may change soon.</description>
      </entry>
      <entry value="8" name="SM2P_ADVICE_FLAGS_GOAL_CONDITIONS_MET">
        <description>The mission's goal conditions hold in the belief (a victim picked up, or all announced victims attempted): entering the hospital goal area ends the mission.</description>
      </entry>
      <entry value="16" name="SM2P_ADVICE_FLAGS_ABOVE_CEILING">
        <description>The belief mean is above the reported cloud ceiling.</description>
      </entry>
    </enum>
    <enum name="SM2P_PILOT_REPORT_FLAGS" bitmask="true">
      <description>Flags of an SM2P_PILOT_REPORT message.</description>
      <entry value="1" name="SM2P_PILOT_REPORT_FLAGS_ADVICE_PRESENT">
        <description>An advice for this step (or, when DELAYED, for the previous step) was available to the pilot.</description>
      </entry>
      <entry value="2" name="SM2P_PILOT_REPORT_FLAGS_DEVIATED">
        <description>The pilot applied another action than the advice.</description>
      </entry>
      <entry value="4" name="SM2P_PILOT_REPORT_FLAGS_DELAYED">
        <description>The pilot reacted one step late: it applied the previous step's advice.</description>
      </entry>
      <entry value="8" name="SM2P_PILOT_REPORT_FLAGS_ON_GROUND">
        <description>After this action the aircraft sits on a landing zone.</description>
      </entry>
      <entry value="16" name="SM2P_PILOT_REPORT_FLAGS_VICTIM_PICKED_UP">
        <description>This action was a successful landing that took a victim on board.</description>
      </entry>
      <entry value="32" name="SM2P_PILOT_REPORT_FLAGS_LOCKSTEP_TIMEOUT">
        <description>Lockstep only: the advice for this step did not arrive before the lockstep timeout.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="27700" name="SM2P_ADVICE">
      <description>The co-pilot companion's advice for one decision epoch (5 s step), sent once per step by the companion (MAV_COMP_ID_ONBOARD_COMPUTER) of the aircraft's system, broadcast. It carries the suggested pilot action (ABT trajectory planner), the mission planner's action and target, the value of the suggestion, a summary of the particle belief it was computed from and planner statistics. A STATUSTEXT with the same advice in words accompanies it for ground stations that do not know this dialect.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Autopilot time (time_boot_ms of the telemetry) of the observation the advice answers: the start of the step.</field>
      <field type="uint32_t" name="step">Decision epoch the advice is for (step k starts at time_boot_ms = 5000 k).</field>
      <field type="uint8_t" name="suggested_action" enum="SM2P_PILOT_ACTION">Suggested pilot action for this step.</field>
      <field type="uint8_t" name="mission_action" enum="SM2P_MISSION_ACTION">Mission planner's current action.</field>
      <field type="uint16_t" name="mission_target_id">Target of the mission action: the roadmap vertex id for MOVE, the mission item seq (MAV_MISSION_TYPE_MISSION plan) of the victim for PICK_UP. UINT16_MAX: none.</field>
      <field type="int32_t" name="mission_target_lat" units="degE7">Latitude of the mission target (vertex or victim landing zone). INT32_MAX: none.</field>
      <field type="int32_t" name="mission_target_lon" units="degE7">Longitude of the mission target. INT32_MAX: none.</field>
      <field type="float" name="mission_target_alt" units="m">Altitude of the mission target, MSL (vertex altitude, or the landing zone's ground). NaN: none.</field>
      <field type="float" name="expected_value">Estimated value Q(b, a) of the suggested action in the belief, in the paper's reward units (discounted with gamma = 0.98).</field>
      <field type="int32_t" name="mean_lat" units="degE7">Belief mean latitude.</field>
      <field type="int32_t" name="mean_lon" units="degE7">Belief mean longitude.</field>
      <field type="float" name="mean_alt" units="m">Belief mean altitude, MSL.</field>
      <field type="float" name="mean_yaw" units="rad">Belief circular-mean heading, from north, clockwise, in [-pi, pi).</field>
      <field type="float" name="mean_speed" units="m/s">Belief mean forward speed.</field>
      <field type="float" name="mean_fuel" units="kg">Belief mean fuel on board.</field>
      <field type="float" name="position_std" units="m">Horizontal spread of the belief: sqrt(var(north) + var(east)) of the particles.</field>
      <field type="float" name="altitude_std" units="m">Standard deviation of the particles' altitude.</field>
      <field type="float" name="effective_sample_size">Effective sample size 1 / sum(w^2) of the normalised particle weights after this step's observation, before resampling.</field>
      <field type="uint32_t" name="particles">Number of particles in the belief.</field>
      <field type="uint16_t" name="mission_region">Roadmap vertex whose region (Voronoi cell) holds the belief (mean state or most mass, see the companion's configuration). UINT16_MAX: unknown.</field>
      <field type="uint32_t" name="episodes">ABT episodes sampled for this step's decision.</field>
      <field type="uint16_t" name="tree_depth">Depth of the deepest belief node under the current root.</field>
      <field type="float" name="planning_ms" units="ms">Wall-clock planning time spent on this step's decision.</field>
      <field type="uint16_t" name="replans">Mission planner replans since start (cumulative).</field>
      <field type="uint16_t" name="flags" enum="SM2P_ADVICE_FLAGS" display="bitmask">Advice flags.</field>
      <extensions/>
      <field type="uint16_t" name="policy_version">Version of the mission planner's policy this step's advice used (1: the initial plan, +1 per replan the mission planner published; 0: no mission policy, e.g. the straight-line guide). A MAVLink 2 extension: older decoders ignore it.</field>
      <field type="float" name="fuel_need" units="kg">Fuel the mission planner expects the rest of the mission to burn from the belief mean: the roadmap SSP's expected remaining mission time (its policy value) times the burn rate; with the straight-line guide the steps to go of the current objective (to the landing zone, or to the hospital) times the burn rate. NaN: unknown. A MAVLink 2 extension.</field>
    </message>
    <message id="27701" name="SM2P_CLOUD_CEILING">
      <description>Cloud-ceiling (cloud base) report from mission control (ground station, system 255, component 190), broadcast: at start, whenever the weather changes and repeated every 12 steps (one minute of simulated time). Flying above the ceiling costs the paper's -10 per step.</description>
      <field type="uint32_t" name="step">Aircraft step from which this ceiling holds (UINT32_MAX: now).</field>
      <field type="float" name="ceiling_m" units="m">Cloud ceiling, MSL.</field>
      <field type="float" name="previous_ceiling_m" units="m">The ceiling before this report, MSL. NaN for the first report.</field>
      <field type="uint16_t" name="report_seq">Report counter, incremented with every change (repeats of an unchanged report keep it).</field>
    </message>
    <message id="27702" name="SM2P_PILOT_REPORT">
      <description>Simulation only: what the simulated pilot applied at a step, sent once per step by the SITL autopilot (component 1) when the step's action is committed, broadcast. A companion must work without it (a real aircraft has no such report).</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Start of the step the action applies to (5000 step).</field>
      <field type="uint32_t" name="step">Step the action applies to.</field>
      <field type="uint8_t" name="applied_action" enum="SM2P_PILOT_ACTION">Action the pilot applied over the step.</field>
      <field type="uint8_t" name="advised_action" enum="SM2P_PILOT_ACTION">Action the advice suggested (NONE when no advice was available).</field>
      <field type="uint32_t" name="advice_step">Step of the advice the pilot used (step, or step - 1 when DELAYED). UINT32_MAX: none.</field>
      <field type="uint8_t" name="flags" enum="SM2P_PILOT_REPORT_FLAGS" display="bitmask">Report flags.</field>
      <field type="uint8_t" name="patients_on_board">Patients on board after this action.</field>
    </message>
  </messages>
</mavlink>
