# Hosts in network namespaces (root): the real processes of a run on separate addresses, with
# Prometheus; then the same run with faults on the wire.
add_test(NAME multihost_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/multihost_test.sh $<TARGET_FILE:viper>
         ${CMAKE_BINARY_DIR}/multihost_run)
add_test(NAME multihost_faults_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/multihost_test.sh $<TARGET_FILE:viper>
         ${CMAKE_BINARY_DIR}/multihost_faults_run --faults)
set_tests_properties(multihost_test multihost_faults_test PROPERTIES TIMEOUT 900 RUN_SERIAL TRUE)
# The Kubernetes manifests (deploy/k8s/): the API's schema (kubernetes-validate in .venv-deploy,
# made by scripts/install_deps.sh), probes, GPU requests, disruption budgets, and agreement with
# configs/cluster-k8s.yaml and viper's flags. A few seconds.
add_test(NAME k8s_manifest_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/k8s_manifest_test.sh $<TARGET_FILE:viper>)
set_tests_properties(k8s_manifest_test PROPERTIES TIMEOUT 120)
# TLS on the learner, captioner and env service: each refusal's reason, then a short PPO run
# under mutual TLS and its audit (loopback; the test makes its CA with openssl). About a minute.
add_test(NAME tls_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/tls_test.sh $<TARGET_FILE:viper>
         ${CMAKE_BINARY_DIR}/tls_test_run)
set_tests_properties(tls_test PROPERTIES TIMEOUT 600 RUN_SERIAL TRUE)
# viper bench intake in miniature: every episode accepted, whole versions delivered. ~15 s.
add_test(NAME bench_intake_smoke_test COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/bench_intake_smoke_test.sh $<TARGET_FILE:viper>)
set_tests_properties(bench_intake_smoke_test PROPERTIES TIMEOUT 300 RUN_SERIAL TRUE)
