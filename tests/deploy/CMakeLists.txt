# Hosts in network namespaces (root): the real processes of a run on separate addresses, with
# Prometheus; then the same run with faults on the wire.
add_test(NAME multihost_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/multihost_test.sh $<TARGET_FILE:viper>
         ${CMAKE_BINARY_DIR}/multihost_run)
add_test(NAME multihost_faults_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/multihost_test.sh $<TARGET_FILE:viper>
         ${CMAKE_BINARY_DIR}/multihost_faults_run --faults)
set_tests_properties(multihost_test multihost_faults_test PROPERTIES TIMEOUT 900 RUN_SERIAL TRUE)
