<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access-control policy (format 0.2.0) for one stylus on one tissue in the root
  namespace: who may publish on the force path and who may call its services. Deny is the
  default: a participant without a certificate of one of these enclaves cannot publish a
  pose, answer a wrench, set a parameter or toggle the force. No enclave may publish /clock
  (the nodes refuse use_sim_time). For named instruments copy each profile with ns="/left",
  ns="/right" (relative names resolve under ns). docs/safety.md, "Who can reach the force
  path", gives the commands that turn this file into a keystore.
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/hapticsub/simulation">
      <profiles>
        <profile ns="/" node="simulation">
          <topics subscribe="ALLOW">
            <topic>stylus/pose</topic>
            <topic>stylus/buttons</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>tissue/wrench</topic>
            <topic>tissue/local_force_model</topic>
            <topic>tissue/mesh</topic>
            <topic>/diagnostics</topic>
            <topic>rosout</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/reset</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/hapticsub/device_driver">
      <profiles>
        <profile ns="/" node="device_driver">
          <topics publish="ALLOW">
            <topic>stylus/pose</topic>
            <topic>stylus/buttons</topic>
            <topic>stylus/force_command</topic>
            <topic>/diagnostics</topic>
            <topic>rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>tissue/wrench</topic>
            <topic>tissue/local_force_model</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/enable_force</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/hapticsub/operator">
      <profiles>
        <profile ns="/" node="operator">
          <topics subscribe="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>stylus/force_command</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>rosout</topic>
          </topics>
          <services request="ALLOW">
            <service>/device_driver/enable_force</service>
            <service>/simulation/reset</service>
            <service>/device_driver/describe_parameters</service>
            <service>/device_driver/get_parameters</service>
            <service>/device_driver/list_parameters</service>
            <service>/device_driver/set_parameters</service>
            <service>/simulation/describe_parameters</service>
            <service>/simulation/get_parameters</service>
            <service>/simulation/list_parameters</service>
            <service>/simulation/set_parameters</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/hapticsub/viewer">
      <profiles>
        <profile ns="/" node="viewer">
          <topics subscribe="ALLOW">
            <topic>stylus/pose</topic>
            <topic>stylus/buttons</topic>
            <topic>stylus/force_command</topic>
            <topic>tissue/wrench</topic>
            <topic>tissue/local_force_model</topic>
            <topic>tissue/mesh</topic>
            <topic>/diagnostics</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>rosout</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
